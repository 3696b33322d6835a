"""The compiled decision (era.retrieval.compiled) against its definition, the NumPy stages of era.retrieval.decide:
bit for bit. Both sum in float64 and round to float32 at each stage's end (the encoder's layers and pooling, the
squared distances, ΔV) and take the softmax through the same ``math.exp`` kernel, so the order of a sum (BLAS's,
NumPy's, the kernel's) moves a float32 only at a rounding boundary; the exact search's distances are summed in the
same order by both.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from era.controllers.era import ERAController, coverage_teacher
from era.eval.perf.latency import flight_scenes
from era.forecast.config import WorldModelConfig
from era.retrieval import compiled
from era.retrieval.compiled import prepared
from era.retrieval.decide import decide
from era.retrieval.index import exact_distances
from era.world.events import Observation
from era.world.probe import engaged_observations
from era.world.spawners.registry import BLOCKS
from utils import curriculum_observations

FIELDS = ("rows", "z", "distances", "indices", "weights", "delta_v", "accepted", "forced_nearest", "cluster", "chosen",
          "confidence", "coverage_fallback_reason", "coverage_fallback_action", "residual", "command")


def _observations() -> list[Observation]:
    """Engaged event lists of both blocks and of a curriculum world."""
    return [engaged_observations(48, 3, "medium"), engaged_observations(48, 4, "extreme"),
            *curriculum_observations(batch=6, steps=12, seed=5)[::3]]


def _rows(obs: Observation, a: int, b: int) -> Observation:
    return Observation(obs.events[a:b], obs.mask[a:b], obs.ego_velocity[a:b], obs.goal_delta[a:b])


@pytest.fixture(scope="module", params=["exact", "ivf"])
def ckpt(request, tiny_checkpoint):
    """The tiny checkpoint behind exact search, or behind IVF-Flat probing 4 of its lists (approximate)."""
    _, base, _ = tiny_checkpoint
    if request.param == "exact":
        bank = base.bank.with_backend("exact")
    else:
        bank = base.bank.with_backend("ivf", replace(base.bank.index_config, ivf_nlist=16, ivf_nprobe=4))
    bank.downweight(np.arange(0, len(bank), 7), 0.01)  # some below the reliability floor: the gate has work
    return replace(base, bank=bank)


def _same(a, b) -> None:
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    np.testing.assert_array_equal(a.gated is None, b.gated is None)
    if a.gated is not None:
        np.testing.assert_array_equal(a.gated, b.gated)


@pytest.mark.every_dispatch
@pytest.mark.parametrize("search", ["kernel", "bank"])
@pytest.mark.parametrize("verify", [False, True])
def test_the_compiled_decision_is_the_numpy_definitions_bit_for_bit(ckpt, verify, search, monkeypatch):
    """Every observation, whole and row by row, searched in the kernel or by the bank's search between the
    kernel's encoder and the rest: the compiled pass's decision is the NumPy stages', bit for bit."""
    big = 10 ** 12 if search == "kernel" else 0
    monkeypatch.setattr(compiled, "KERNEL_SCAN", big)
    monkeypatch.setattr(compiled, "KERNEL_IVF", big)
    cfg = replace(ckpt.era, verify=verify)
    teacher = coverage_teacher(cfg)
    prep = prepared(ckpt)
    assert prep is not None and compiled.in_kernel(prep, 1) == (search == "kernel")
    rows = 0
    for obs in _observations():
        for part in (obs, _rows(obs, 0, 1), _rows(obs, 1, 4)):
            a = decide(ckpt, cfg, part, teacher=teacher, compiled=True)
            _same(a, decide(ckpt, cfg, part, teacher=teacher, compiled=False))
        rows += obs.batch_size
    assert rows > 100


@pytest.mark.parametrize("block", BLOCKS)
def test_the_compiled_decision_is_the_definitions_on_mid_flight_scenes_of_every_block(ckpt, block):
    """Mid-flight event lists of every benchmark block (VPF flying the protocol's goals, as ``era latency``
    samples them), decided by the deployed controller (its check on the world model, the wide search on
    warning) compiled and through the NumPy stages: the same commands and traces."""
    scenes = flight_scenes(4, scenes=3, block=block)
    compiled_era, definition = (ERAController(ckpt, world_model=WorldModelConfig(), compiled=c) for c in (True, False))
    for c in (compiled_era, definition):
        c.reset(0, 4)
    for obs in scenes:
        np.testing.assert_array_equal(compiled_era.act(obs), definition.act(obs))
        _same(compiled_era.last_decision, definition.last_decision)
    assert compiled_era.stats() == definition.stats()


def test_exact_distances_sum_over_the_dimension_in_order():
    """The definition's float64 sums are taken in index order, as the kernel's (NumPy's reduction over a first axis)."""
    rng = np.random.default_rng(0)
    z = (rng.standard_normal((50, 128)) * 10.0 ** rng.uniform(-3, 3, (50, 128))).astype(np.float32)
    q = z[:7] + rng.standard_normal((7, 128)).astype(np.float32)
    rows = np.tile(np.arange(50), (7, 1))
    want = np.zeros((7, 50))
    for d in range(128):
        want += (z[:, d].astype(np.float64)[None] - q[:, d, None].astype(np.float64)) ** 2
    np.testing.assert_array_equal(exact_distances(q, z, rows), want.astype(np.float32))


@pytest.mark.every_dispatch
def test_the_compiled_pass_repeats_bit_for_bit_and_batched_is_per_row(ckpt):
    """The same inputs give the same bits: again, from a fresh preparation, and row by row."""
    cfg = replace(ckpt.era, verify=False)
    teacher = coverage_teacher(cfg)
    obs = engaged_observations(24, 9, "extreme")
    a = decide(ckpt, cfg, obs, teacher=teacher, compiled=True)
    ckpt.compiled = None
    b = decide(ckpt, cfg, obs, teacher=teacher, compiled=True)
    fields = ("z", "distances", "indices", "weights", "delta_v", "accepted", "cluster", "chosen", "confidence", "command")
    for f in fields:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    for j in range(obs.batch_size):
        one = Observation(obs.events[j:j + 1], obs.mask[j:j + 1], obs.ego_velocity[j:j + 1], obs.goal_delta[j:j + 1])
        c = decide(ckpt, cfg, one, teacher=teacher, compiled=True)
        for f in ("z", "distances", "indices", "weights", "delta_v", "confidence"):
            np.testing.assert_array_equal(getattr(c, f)[0], getattr(a, f)[j], err_msg=f)
        np.testing.assert_array_equal(c.command[0], a.command[j])


def test_a_changed_bank_is_prepared_again(ckpt):
    """An appended entry, a replaced one and a lowered reliability are seen at the next decision."""
    ckpt = replace(ckpt, bank=ckpt.bank.with_backend(ckpt.bank.backend, ckpt.bank.index_config))
    cfg = replace(ckpt.era, verify=False, reliability_floor=0.0)
    teacher = coverage_teacher(cfg)
    obs = engaged_observations(8, 11, "medium")
    first = decide(ckpt, cfg, obs, teacher=teacher, compiled=True)
    before = prepared(ckpt)
    bank = ckpt.bank
    q = np.unique(first.z, axis=0, return_index=True)[1][:3]  # three queries of distinct latents
    new = bank.add(first.z[q[:2]], np.ones((2, 3), np.float32), first.z[q[:2]], 1)  # entries at two of them
    got = decide(ckpt, cfg, obs, teacher=teacher, compiled=True)
    assert prepared(ckpt).layout is not before.layout
    np.testing.assert_array_equal(got.indices[q[:2], 0], new)
    np.testing.assert_array_equal(got.distances[q[:2], 0], 0.0)
    bank.replace(int(new[0]), first.z[q[2]], np.ones(3, np.float32), first.z[q[2]], 1)  # now at the third's
    got = decide(ckpt, cfg, obs, teacher=teacher, compiled=True)
    assert got.indices[q[2], 0] == new[0] and got.distances[q[2], 0] == 0.0
    assert new[0] not in got.indices[q[0]]
    ref = decide(ckpt, cfg, obs, teacher=teacher, compiled=False)  # the definition on the changed bank
    np.testing.assert_array_equal(got.indices[:, 0], ref.indices[:, 0])
    bank.downweight(got.indices[:, 0], 1e-3)  # read live: no preparation needed
    gated = decide(ckpt, replace(cfg, reliability_floor=0.05), obs, teacher=teacher, compiled=True)
    assert gated.gated is not None and gated.gated[:, 0].all()


def test_a_backend_without_a_compiled_search_flies_the_definition(tiny_checkpoint):
    _, base, _ = tiny_checkpoint
    ckpt = replace(base, bank=base.bank.with_backend("hnsw"))
    assert prepared(ckpt) is None
    obs = engaged_observations(8, 2, "extreme")
    a = ERAController(ckpt, compiled=True).act(obs)
    np.testing.assert_array_equal(a, ERAController(ckpt).act(obs))
