"""The compiled decision (era.retrieval.compiled) against its definition, the NumPy stages of era.retrieval.decide.

Tolerances, and why: the definition's encoder sums its float32 products in ``sgemm``'s order, FAISS sums
squared distances in float32 (its BLAS path as ‖q‖² + ‖x‖² − 2q·x), and its softmax runs in float32; the
compiled pass sums in index order, distances and ΔV in float64. So the latents agree to ``Z_RTOL`` /
``Z_ATOL``, distances to ``D_RTOL`` relative (plus ``D_ATOL`` absolute), weights, ΔV, the fused residual and
the commands to ``W_ATOL``; indices and the discrete outcomes are equal wherever the definition's own
distances do not tie within that tolerance (where they do, the two may order the tied entries otherwise).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from era.controllers.era import ERAController, coverage_teacher
from era.retrieval.compiled import D_ATOL, D_RTOL, Z_ATOL, Z_RTOL, prepared
from era.retrieval.decide import decide
from era.world.events import Observation
from era.world.probe import engaged_observations
from utils import curriculum_observations

#: Weights, ΔV (relative to its scale), fused residuals and commands (m/s).
W_ATOL = 1e-4


def _observations() -> list[Observation]:
    """Engaged event lists of both blocks and of a curriculum world."""
    return [engaged_observations(48, 3, "medium"), engaged_observations(48, 4, "extreme"),
            *curriculum_observations(batch=6, steps=12, seed=5)[::3]]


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


def _compare(a, b, samples: int) -> dict[str, int]:
    """Hold compiled ``a`` to definition ``b`` (``samples``: the calibration's distances); returns how many rows
    tie (indices ordered otherwise)."""
    np.testing.assert_array_equal(a.rows, b.rows)
    np.testing.assert_allclose(a.z, b.z, rtol=Z_RTOL, atol=Z_ATOL)
    found = np.isfinite(b.distances)
    np.testing.assert_array_equal(np.isfinite(a.distances), found)
    scale = np.einsum("nd,nd->n", b.z.astype(float), b.z)[:, None] + 1.0
    assert (np.abs(np.where(found, a.distances.astype(float) - b.distances, 0))
            <= D_RTOL * np.where(found, b.distances, 0) + D_ATOL * scale).all()
    tie = (a.indices != b.indices).any(axis=1)  # explained by the check above: the sorted distances agree
    same = ~tie
    for field in ("accepted", "cluster", "chosen", "forced_nearest", "coverage_fallback_reason"):
        np.testing.assert_array_equal(getattr(a, field)[same], getattr(b, field)[same], err_msg=field)
    np.testing.assert_array_equal(a.gated is None, b.gated is None)
    if a.gated is not None:
        np.testing.assert_array_equal(a.gated[same], b.gated[same])
    np.testing.assert_allclose(a.weights[same], b.weights[same], atol=W_ATOL)
    dv_scale = np.abs(b.delta_v[same]).max(initial=1.0)
    np.testing.assert_allclose(a.delta_v[same], b.delta_v[same], atol=W_ATOL * dv_scale)
    rows = a.rows[same]
    np.testing.assert_allclose(a.residual[rows], b.residual[rows], atol=W_ATOL)
    np.testing.assert_allclose(a.command[rows], b.command[rows], atol=W_ATOL)
    if b.confidence is not None:  # coverage is a step function of d: a distance at a step moves it by one sample
        step = 1.0 / samples
        assert (np.abs(a.confidence - b.confidence)[same] <= step + 1e-6).all()
    return {"rows": len(a.rows), "ties": int(tie.sum())}


@pytest.mark.parametrize("verify", [False, True])
def test_the_compiled_decision_is_the_numpy_definitions(ckpt, verify):
    """Every observation: the compiled pass's decision against the NumPy stages', within the stated tolerances."""
    cfg = replace(ckpt.era, verify=verify)
    teacher = coverage_teacher(cfg)
    assert prepared(ckpt) is not None
    counts = {"rows": 0, "ties": 0}
    for obs in _observations():
        c = _compare(decide(ckpt, cfg, obs, teacher=teacher), decide(ckpt, cfg, obs, teacher=teacher, compiled=False),
                     len(ckpt.calibration.nn_distances))
        counts = {key: counts[key] + c[key] for key in counts}
    assert counts["rows"] > 100
    assert counts["ties"] <= 0.25 * counts["rows"], counts  # ties are the bank's near-duplicate latents


@pytest.mark.every_dispatch
def test_the_compiled_pass_repeats_bit_for_bit_and_batched_is_per_row(ckpt):
    """The same inputs give the same bits: again, from a fresh preparation, and row by row."""
    cfg = replace(ckpt.era, verify=False)
    teacher = coverage_teacher(cfg)
    obs = engaged_observations(24, 9, "extreme")
    a = decide(ckpt, cfg, obs, teacher=teacher)
    ckpt.compiled = None
    b = decide(ckpt, cfg, obs, teacher=teacher)
    fields = ("z", "distances", "indices", "weights", "delta_v", "accepted", "cluster", "chosen", "confidence", "command")
    for f in fields:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    for j in range(obs.batch_size):
        one = Observation(obs.events[j:j + 1], obs.mask[j:j + 1], obs.ego_velocity[j:j + 1], obs.goal_delta[j:j + 1])
        c = decide(ckpt, cfg, one, teacher=teacher)
        for f in ("z", "distances", "indices", "weights", "delta_v", "confidence"):
            np.testing.assert_array_equal(getattr(c, f)[0], getattr(a, f)[j], err_msg=f)
        np.testing.assert_array_equal(c.command[0], a.command[j])


def test_a_changed_bank_is_prepared_again(ckpt):
    """An appended entry, a replaced one and a lowered reliability are seen at the next decision."""
    ckpt = replace(ckpt, bank=ckpt.bank.with_backend(ckpt.bank.backend, ckpt.bank.index_config))
    cfg = replace(ckpt.era, verify=False, reliability_floor=0.0)
    teacher = coverage_teacher(cfg)
    obs = engaged_observations(8, 11, "medium")
    first = decide(ckpt, cfg, obs, teacher=teacher)
    before = prepared(ckpt)
    bank = ckpt.bank
    q = np.unique(first.z, axis=0, return_index=True)[1][:3]  # three queries of distinct latents
    new = bank.add(first.z[q[:2]], np.ones((2, 3), np.float32), first.z[q[:2]], 1)  # entries at two of them
    got = decide(ckpt, cfg, obs, teacher=teacher)
    assert prepared(ckpt).layout is not before.layout
    np.testing.assert_array_equal(got.indices[q[:2], 0], new)
    np.testing.assert_array_equal(got.distances[q[:2], 0], 0.0)
    bank.replace(int(new[0]), first.z[q[2]], np.ones(3, np.float32), first.z[q[2]], 1)  # now at the third's
    got = decide(ckpt, cfg, obs, teacher=teacher)
    assert got.indices[q[2], 0] == new[0] and got.distances[q[2], 0] == 0.0
    assert new[0] not in got.indices[q[0]]
    ref = decide(ckpt, cfg, obs, teacher=teacher, compiled=False)  # the definition on the changed bank
    np.testing.assert_array_equal(got.indices[:, 0], ref.indices[:, 0])
    bank.downweight(got.indices[:, 0], 1e-3)  # read live: no preparation needed
    gated = decide(ckpt, replace(cfg, reliability_floor=0.05), obs, teacher=teacher)
    assert gated.gated is not None and gated.gated[:, 0].all()


def test_a_backend_without_a_compiled_search_flies_the_definition(tiny_checkpoint):
    _, base, _ = tiny_checkpoint
    ckpt = replace(base, bank=base.bank.with_backend("hnsw"))
    assert prepared(ckpt) is None
    obs = engaged_observations(8, 2, "extreme")
    a = ERAController(ckpt).act(obs)
    np.testing.assert_array_equal(a, ERAController(ckpt, compiled=False).act(obs))
