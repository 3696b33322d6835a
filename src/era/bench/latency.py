"""``era latency`` (the paper's Table IV): per-stage timing of the deployed pipeline.

Protocol (the paper's): for each stage, 30 warm-up calls, then 200 timed calls on the same
inputs; mean, p50, p95, p99 in ms. Stages: encoder, bank retrieval (search + weights),
stability filter, fusion (CWS + command), and the whole decision. Measured at batch 1 and
batch 256, in float32 and in float16 (NumPy float16 weights and inputs, FAISS fp16 codes for
retrieval; CPUs without float16 arithmetic emulate it, so it may well be slower — reported as
measured), with the thread counts printed.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..checkpoint import Checkpoint
from ..config import CurriculumConfig, WorldConfig
from ..encoder import EncoderParams
from ..events import Observation, observe
from ..policy import decide, stage_encode, stage_filter, stage_retrieve
from ..selection import fuse
from ..world.sim import World
from ..world.spawners import CurriculumSpawner

WARMUP, ITERS = 30, 200
FORMAT, VERSION = "era-latency", 1


def timings(fn: Callable[[], Any], warmup: int = WARMUP, iters: int = ITERS) -> dict[str, float]:
    """Mean / p50 / p95 / p99 wall time of ``fn()`` in ms."""
    for _ in range(warmup):
        fn()
    t = np.empty(iters)
    for i in range(iters):
        tic = time.perf_counter()
        fn()
        t[i] = time.perf_counter() - tic
    t *= 1e3
    return {"mean_ms": float(t.mean()), "p50_ms": float(np.percentile(t, 50)), "p95_ms": float(np.percentile(t, 95)),
            "p99_ms": float(np.percentile(t, 99))}


def engaged_observations(batch: int, seed: int = 0, block: str = "extreme", steps: int = 40) -> Observation:
    """A batch of real, non-empty event lists from the benchmark's curriculum."""
    world = World(WorldConfig(), batch, CurriculumSpawner(CurriculumConfig(profile=block)))
    world.reset(np.random.default_rng(seed))
    obs = observe(world.state)
    for _ in range(steps):
        world.step(np.tile([3.0, 1.2, 0.2], (batch, 1)))
        obs = observe(world.state)
        if obs.mask.any(axis=1).all():
            break
    return obs


def half_precision(ckpt: Checkpoint) -> Checkpoint:
    """The same model with float16 encoder weights and float16 (FAISS SQ) retrieval codes."""
    enc = EncoderParams(**{k: v.astype(np.float16) for k, v in ckpt.encoder.as_dict().items()})
    bank = ckpt.bank.with_backend("sq-fp16")
    return replace(ckpt, encoder=enc, bank=bank, era=replace(ckpt.era, backend="sq-fp16"))


def stage_table(ckpt: Checkpoint, obs: Observation, warmup: int = WARMUP, iters: int = ITERS
                ) -> dict[str, dict[str, float]]:
    """Per-stage and end-to-end timings on one observation batch."""
    cfg = ckpt.era

    def timed(fn: Callable[[], Any]) -> dict[str, float]:
        return timings(fn, warmup, iters)

    rows = np.nonzero(obs.mask.any(axis=1))[0]
    z = stage_encode(ckpt, obs, rows)
    d, idx, w, actions = stage_retrieve(ckpt, cfg, z)
    dv, accepted, fallback = stage_filter(ckpt, cfg, z, idx, actions)
    return {
        "encoder": timed(lambda: stage_encode(ckpt, obs, rows)),
        "knowledge_bank": timed(lambda: stage_retrieve(ckpt, cfg, z)),
        "stabilizer": timed(lambda: stage_filter(ckpt, cfg, z, idx, actions)),
        "action_fusion": timed(lambda: fuse(actions, w, accepted, cfg.cws, cfg.cws_threshold)),
        "end_to_end": timed(lambda: decide(ckpt, cfg, obs)),
    }


def thread_info() -> dict[str, Any]:
    import faiss
    from threadpoolctl import threadpool_info

    return {"cpu_count": os.cpu_count(), "blas": [{"api": i.get("internal_api"), "threads": i.get("num_threads")}
                                                   for i in threadpool_info()],
            "faiss_omp_threads": faiss.omp_get_max_threads()}


def footprint(ckpt: Checkpoint) -> dict[str, float]:
    params = sum(a.nbytes for a in ckpt.encoder.as_dict().values()) + ckpt.dynamics.psi.nbytes + ckpt.dynamics.gamma.nbytes
    return {"parameters_mb": params / 1e6, "bank_payload_mb": ckpt.bank.payload_bytes / 1e6,
            "bank_size": len(ckpt.bank)}


def measure_latency(ckpt: Checkpoint, batches: tuple[int, ...] = (1, 256), threads: int = 1,
                    precisions: tuple[str, ...] = ("float32", "float16"), compare_mpc: bool = True,
                    batch_threads: int | None = None, warmup: int = WARMUP, iters: int = ITERS) -> dict[str, Any]:
    """Table IV for ``ckpt`` on this machine: batch 1 on ``threads`` threads, larger batches on
    ``batch_threads`` (default: the same)."""
    import faiss
    from threadpoolctl import threadpool_limits

    batch_threads = batch_threads or threads
    out: dict[str, Any] = {"format": FORMAT, "version": VERSION, "footprint": footprint(ckpt),
                           "backend": ckpt.bank.backend, "threads": threads,
                           "batch_threads": batch_threads, "warmup": warmup, "iterations": iters, "results": {},
                           "thread_info": {}}
    models = {"float32": ckpt}
    if "float16" in precisions:
        models["float16"] = half_precision(ckpt)
    for b in batches:
        # retrieval (FAISS, OpenMP) gets the threads; the small matrix products stay on one BLAS
        # thread, whose idle spinning would otherwise compete with FAISS for the same cores
        n_threads = threads if b == 1 else batch_threads
        with threadpool_limits(threads, user_api="blas"):
            faiss.omp_set_num_threads(n_threads)
            out["thread_info"][f"batch{b}"] = thread_info()
            obs = engaged_observations(b)
            for name, model in models.items():
                out["results"][f"{name}/batch{b}"] = stage_table(model, obs, warmup, iters)
        e2e = out["results"][f"float32/batch{b}"]["end_to_end"]
        out.setdefault("decisions_per_s", {})[f"batch{b}"] = b / (e2e["mean_ms"] / 1e3)
    faiss.omp_set_num_threads(threads)
    if compare_mpc:
        with threadpool_limits(threads, user_api="blas"):
            out["mpc_batch1"] = mpc_latency(engaged_observations(1), warmup, iters)
        if out["mpc_batch1"] is not None and "float32/batch1" in out["results"]:
            out["era_speedup_over_mpc"] = out["mpc_batch1"]["mean_ms"] / \
                out["results"]["float32/batch1"]["end_to_end"]["mean_ms"]
    return out


def mpc_latency(obs: Observation, warmup: int = WARMUP, iters: int = ITERS) -> dict[str, float] | None:
    """The acados MPC's decision time on the same observation (None if acados is unavailable)."""
    from ..controllers.mpc import AcadosUnavailable, MPCController

    try:
        mpc = MPCController()
    except AcadosUnavailable:
        return None
    mpc.reset(0, obs.batch_size)
    return timings(lambda: mpc.act(obs), warmup, iters)


def write_latency(report: dict[str, Any], out: str | os.PathLike) -> None:
    """``latency.json`` and ``latency.txt`` (the printed table) under ``out``."""
    from ..io import write_json, write_text

    write_json(Path(out) / "latency.json", report)
    write_text(Path(out) / "latency.txt", format_latency(report))


def read_latency(path: str | os.PathLike) -> dict[str, Any]:
    from ..io import read_json

    return read_json(path, FORMAT, VERSION, "latency report")


def format_latency(report: dict[str, Any]) -> str:
    lines = [f"backend {report['backend']}, {report['threads']} thread(s) at batch 1, {report['batch_threads']} for "
             f"larger batches; parameters "
             f"{report['footprint']['parameters_mb']:.3f} MB, bank payload {report['footprint']['bank_payload_mb']:.2f} MB "
             f"({report['footprint']['bank_size']} entries)"]
    for key, stages in report["results"].items():
        lines.append(f"{key}:")
        lines.append(f"  {'stage':<16}{'mean':>9}{'p50':>9}{'p95':>9}{'p99':>9}  (ms)")
        for stage, t in stages.items():
            lines.append(f"  {stage:<16}{t['mean_ms']:>9.4f}{t['p50_ms']:>9.4f}{t['p95_ms']:>9.4f}{t['p99_ms']:>9.4f}")
    for key, rate in report.get("decisions_per_s", {}).items():
        lines.append(f"decisions/s at {key} (float32): {rate:,.0f}")
    mpc = report.get("mpc_batch1")
    if mpc:
        lines.append(f"acados MPC decision, batch 1: mean {mpc['mean_ms']:.3f} ms, p50 {mpc['p50_ms']:.3f} ms; "
                     f"ERA is {report['era_speedup_over_mpc']:.1f}x faster")
    return "\n".join(lines)
