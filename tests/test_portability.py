"""What another CPU would compute, seen on this one: the bit-for-bit tests pass again under another CPU
family's dispatch (:func:`era.machine.other_dispatch_env`), and the stages that move with it are named."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from era import machine

TESTS = Path(__file__).parent


def _other_env() -> dict[str, str]:
    """This environment under the other dispatch, without the parent pytest's worker variables."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_")}
    return {**env, **machine.other_dispatch_env()}


def _probe(env: dict[str, str]) -> dict[str, str]:
    r = subprocess.run([sys.executable, str(TESTS / "dispatch_probe.py")], env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def probes() -> tuple[dict[str, str], dict[str, str]]:
    """The probe's hashes in a new process on this machine's dispatch, and on the other one's."""
    here = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_")}
    return _probe(here), _probe(_other_env())


def test_the_other_dispatch_is_another_code_path(probes):
    here, other = probes
    assert here["fingerprint"] == machine.fingerprint() != other["fingerprint"]


@pytest.mark.parametrize("stage", ["world: VPF's flights", "planner: commands",
                                   "bank: search of fixed latents, one at a time", "bank: search of fixed latents, batched"])
def test_the_world_the_planner_and_the_bank_search_do_not_move_with_the_dispatch(probes, stage):
    """The simulator (float64, scalar libm), the compiled forecast and search (numba, no reassociation)
    and FAISS's scan (one AVX2 build in the wheel, whatever the CPU) give the same bits on both paths."""
    here, other = probes
    assert here[stage] == other[stage]


@pytest.mark.parametrize("stage", ["encoder: latents", "verified ERA: fusion weights", "verified ERA: commands",
                                   "NumPy definition: encoder latents", "NumPy definition: fusion weights",
                                   "NumPy definition: commands"])
def test_the_verified_decision_is_the_same_under_every_dispatch(probes, stage):
    """The decision's compiled pass (era.retrieval.compiled: fixed summation orders, float64 ``math.exp``, no
    BLAS, no NumPy ufunc) and its NumPy definition (float64 sums rounded to float32 at each stage's end, so BLAS's
    order moves no float32 but at a rounding boundary; the softmax through the same ``math.exp`` kernel) and the
    verification give the same bits on both paths."""
    here, other = probes
    assert here[stage] == other[stage]


def test_the_bit_for_bit_tests_pass_under_another_cpus_dispatch():
    """The second pass: every test marked ``every_dispatch`` (compiled against NumPy bit for bit, batched
    against per-row, the paper's refinement against its definition, the stored integer summaries) runs
    again in a new process on the other dispatch, so that a change that holds on one CPU family only
    fails on the developer's own machine."""
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", "-m", "every_dispatch",
                        "-rs", str(TESTS)], env=_other_env(), capture_output=True, text=True, timeout=900, cwd=TESTS.parent)
    tail = r.stdout[-4000:]
    assert r.returncode == 0, tail
    assert " passed" in tail.splitlines()[-1], tail
