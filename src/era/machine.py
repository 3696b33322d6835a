"""Which machine computed a number: the CPU and the code paths NumPy, OpenBLAS and torch dispatch to on it.

The same seed gives the same numbers only on the same dispatch: NumPy picks its SIMD loops
(``exp``, ``einsum``, reductions) by CPU, and OpenBLAS its ``sgemm`` kernel (docs/hardening.md,
"Where a decision depends on the CPU"). :func:`dispatch` names those choices, :func:`fingerprint`
hashes the ones that move results, and :func:`other_dispatch_env` gives the environment variables
that make this machine take another path, so a test can see what another CPU would compute.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import platform
from typing import Any

#: NumPy's x86 dispatch groups above its X86_V2 baseline, highest last.
_AVX512_GROUPS = ("X86_V4", "AVX512_ICL", "AVX512_SPR")
#: OpenBLAS core types with AVX-512 kernels; the next lower family is Haswell's (AVX2).
_AVX512_CORES = ("skylakex", "cooperlake", "sapphirerapids")


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _numpy_simd() -> list[str]:
    """NumPy's dispatch targets in use in this process (a target disabled by
    ``NPY_DISABLE_CPU_FEATURES`` is left out)."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    return [t for t in __cpu_dispatch__ if __cpu_features__.get(t)]


def _blas() -> list[dict[str, str]]:
    """Every BLAS threadpoolctl sees in this process (NumPy's, SciPy's and FAISS's OpenBLAS), with the
    kernel family each chose."""
    from threadpoolctl import threadpool_info

    found = {(i.get("prefix", ""), str(i.get("version")), str(i.get("architecture")))
             for i in threadpool_info() if i.get("user_api") == "blas"}
    return [{"library": lib, "version": version, "kernels": kernels} for lib, version, kernels in sorted(found)]


def dispatch() -> dict[str, Any]:
    """This process's CPU and the code paths its numerical libraries took (JSON-ready).

    Loads NumPy, SciPy's linear algebra and FAISS first, so that every BLAS the project uses shows
    whatever was imported before (torch, whose kernels only training uses, is left out: importing it
    here would cost a second).
    """
    return copy.deepcopy(_dispatch())


@functools.cache
def _dispatch() -> dict[str, Any]:
    import faiss  # noqa: F401  (FAISS's own OpenBLAS: a batched exact search uses its sgemm)
    import numpy as np
    import scipy.linalg  # noqa: F401  (SciPy's own OpenBLAS)

    return {"cpu": _cpu_model(), "numpy": np.__version__, "numpy_simd": _numpy_simd(), "blas": _blas()}


def fingerprint(info: dict[str, Any] | None = None) -> str:
    """A 16-hex-digit hash of what moves floating-point results between machines: NumPy's
    version and SIMD targets, and each BLAS's version and kernels (not the CPU's name: two CPUs
    that dispatch alike compute alike)."""
    info = dispatch() if info is None else info
    key = {"numpy": info["numpy"], "numpy_simd": info["numpy_simd"], "blas": info["blas"]}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def describe(info: dict[str, Any] | None = None) -> str:
    """One line for a report: the CPU, NumPy's highest SIMD target and the BLAS kernels."""
    info = dispatch() if info is None else info
    simd = info["numpy_simd"][-1] if info["numpy_simd"] else "baseline"
    kernels = ", ".join(dict.fromkeys(f"{b['library']} {b['kernels']}" for b in info["blas"])) or "no BLAS"
    return f"{info['cpu']} (NumPy {simd}; {kernels}; fingerprint {fingerprint(info)})"


def made_on(info: dict[str, Any] | None = None) -> str:
    """The sentence a report carries about the machine that made its numbers (``info``: the
    :func:`dispatch` recorded in its results; this process's when None)."""
    return (f"Made on {describe(info)}. Numbers that ERA's decisions shape (its rows, DAgger corrections, "
            "refined banks) are exact only where the fingerprint is the same; on another CPU family they move, "
            "by more than intervals over episodes cover (docs/hardening.md, where a decision depends on the CPU).")


def other_dispatch_env(info: dict[str, Any] | None = None) -> dict[str, str]:
    """Environment variables that make a new process on this machine take the code paths of
    another CPU family: on an AVX-512 machine an AVX2 one's, on an AVX2 machine the SSE baseline.

    NumPy (``NPY_DISABLE_CPU_FEATURES``, its dispatch groups), OpenBLAS (``OPENBLAS_CORETYPE``,
    read by NumPy's and FAISS's copies), torch (``ATEN_CPU_CAPABILITY``), MKL
    (``MKL_ENABLE_INSTRUCTIONS``) and numba (``NUMBA_CPU_NAME``: kernels built for a generic x86-64).
    """
    info = dispatch() if info is None else info
    wide = any(t in _AVX512_GROUPS for t in info["numpy_simd"])
    numpy_off = [t for t in info["numpy_simd"] if t in _AVX512_GROUPS] if wide else list(info["numpy_simd"])
    avx512_blas = any(b["kernels"].lower() in _AVX512_CORES for b in info["blas"])
    env = {"OPENBLAS_CORETYPE": "Haswell" if avx512_blas else "Sandybridge",
           "ATEN_CPU_CAPABILITY": "avx2" if wide else "default",
           "MKL_ENABLE_INSTRUCTIONS": "AVX2" if wide else "SSE4_2",
           "NUMBA_CPU_NAME": "generic"}
    if numpy_off:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(numpy_off)
    return env


__all__ = ["describe", "dispatch", "fingerprint", "made_on", "other_dispatch_env"]
