"""Property-based tests (hypothesis): odd but finite input never yields an undefined command.

Invariants: finite observations give finite commands with ‖v‖ ≤ v_max and one trace per
environment, from every controller and every ERA stage; non-finite, out-of-range or
malformed input raises an InputError that names what is wrong.
"""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from era.codes import EVENT_DIM, MAX_MAGNITUDE
from era.controllers.era import ERAController, coverage_teacher
from era.controllers.registry import CONTROLLERS, make_controller
from era.errors import InputError
from era.retrieval.bank import KnowledgeBank
from era.retrieval.decide import decide
from era.retrieval.dynamics import LatentDynamics, clamp_spectrum, stability_mask
from era.retrieval.encoder import encode
from era.retrieval.selection import fuse
from era.world.events import REL_POS, make_observation

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SCALES = (0.0, 1e-9, 1e-3, 1.0, 30.0, 1e3, MAX_MAGNITUDE)


@st.composite
def observations(draw, max_batch=3, max_events=64):
    """Event batches of 0–64 entities per list with magnitudes from 0 to the allowed maximum,
    duplicated and coincident intruders, the ego inside an intruder, empty lists."""
    B = draw(st.integers(1, max_batch))
    K = draw(st.integers(0, max_events))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    scale = draw(st.sampled_from(SCALES))
    events = rng.uniform(-1, 1, (B, K, EVENT_DIM)) * scale
    events[..., 0] = rng.integers(0, 3, (B, K))
    mask = rng.random((B, K)) < draw(st.sampled_from((0.0, 0.3, 1.0)))
    if K >= 2 and draw(st.booleans()):  # duplicated intruders
        events[:, 1] = events[:, 0]
        mask[:, 1] = mask[:, 0]
    if K and draw(st.booleans()):  # coincident with the ego (inside it)
        events[:, 0, REL_POS] = rng.uniform(-1, 1, (B, 3)) * draw(st.sampled_from((0.0, 1e-12, 0.1)))
    events *= mask[..., None]
    ego = rng.uniform(-1, 1, (B, 3)) * draw(st.sampled_from((0.0, 1.0, 5.0, 1e3)))
    goal = rng.uniform(-1, 1, (B, 3)) * draw(st.sampled_from((0.0, 1e-9, 0.5, 30.0, MAX_MAGNITUDE)))
    return make_observation(events, mask, ego, goal)


def check_command(cmd, batch, v_max):
    assert cmd.shape == (batch, 3)
    assert np.isfinite(cmd).all()
    assert (np.linalg.norm(cmd, axis=1) <= v_max * (1 + 1e-9)).all()


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_every_controller_gives_a_finite_bounded_command_and_a_trace(name, controller_options):
    ctrl = make_controller(name, **controller_options(name))
    n_examples = 40 if name == "mpc" else 120

    @settings(SETTINGS, max_examples=n_examples)
    @given(obs=observations())
    def prop(obs):
        ctrl.reset(seed=0, batch_size=obs.batch_size)
        check_command(ctrl.act(obs), obs.batch_size, ctrl.v_max)
        cmd, traces = ctrl.act_with_trace(obs)
        check_command(cmd, obs.batch_size, ctrl.v_max)
        assert len(traces) == obs.batch_size and all(t["controller"] for t in traces)

    prop()


@SETTINGS
@given(obs=observations(max_batch=4))
def test_encoder_is_finite_and_ignores_the_order_of_events(obs):
    ckpt = _TINY["ckpt"]
    z = encode(ckpt.encoder, obs)
    assert z.shape == (obs.batch_size, ckpt.encoder.latent_dim) and np.isfinite(z).all()
    empty = ~obs.mask.any(axis=1) if obs.mask.shape[1] else np.ones(obs.batch_size, bool)
    assert (z[empty] == 0).all()
    if obs.mask.shape[1] > 1:
        perm = np.random.default_rng(0).permutation(obs.mask.shape[1])
        shuffled = make_observation(obs.events[:, perm], obs.mask[:, perm], obs.ego_velocity, obs.goal_delta)
        np.testing.assert_allclose(encode(ckpt.encoder, shuffled), z, rtol=1e-3, atol=1e-3 * (1 + np.abs(z).max()))


_TINY: dict = {}


@pytest.fixture(autouse=True, scope="module")
def _tiny(tiny_checkpoint):
    """The tiny checkpoint for the @given tests (hypothesis takes no function-scoped fixtures)."""
    _TINY["ckpt"] = tiny_checkpoint[1]


@SETTINGS
@given(n=st.integers(1, 40), k=st.integers(1, 8), seed=st.integers(0, 2**32 - 1),
       scale=st.sampled_from((0.0, 1e-6, 1.0, 1e4)), backend=st.sampled_from(("exact", "hnsw", "ivf", "sq-fp16")))
def test_bank_search_returns_valid_sorted_neighbours(n, k, seed, scale, backend):
    rng = np.random.default_rng(seed)
    z = (rng.normal(size=(n, 8)) * scale).astype(np.float32)
    if n > 2:
        z[1] = z[0]  # a duplicate entry
    bank = KnowledgeBank(8, backend)
    bank.add(z, rng.normal(size=(n, 3)), z, 0)
    q = (rng.normal(size=(3, 8)) * scale).astype(np.float32)
    k = min(k, n)
    d, idx = bank.search(q, k)
    assert d.shape == idx.shape == (3, k)
    found = idx >= 0
    assert ((idx < n) & (idx >= -1)).all() and np.isfinite(d[found]).all() and (d[found] >= 0).all()
    assert (np.diff(np.where(found, d, np.inf), axis=1) >= -1e-3 * (1 + scale ** 2)).all()
    if backend == "exact":
        assert found.all()
        brute = ((q[:, None, :] - z[None]) ** 2).sum(-1)
        np.testing.assert_allclose(d, np.sort(brute, axis=1)[:, :k], rtol=1e-4, atol=1e-4 * (1 + scale ** 2))


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), B=st.integers(1, 12), k=st.integers(1, 6),
       zero_actions=st.booleans(), reject_all=st.booleans(), cws=st.booleans())
def test_filter_and_fusion_always_leave_a_convex_choice(seed, B, k, zero_actions, reject_all, cws):
    rng = np.random.default_rng(seed)
    dyn = LatentDynamics(clamp_spectrum(rng.normal(size=(6, 6))), rng.normal(size=(6, 3)).astype(np.float32))
    z = rng.normal(size=(B, 6)).astype(np.float32)
    actions = rng.normal(size=(B, k, 3)) * (0.0 if zero_actions else rng.choice([1e-8, 1.0, 5.0]))
    dv = dyn.energy_change(z, actions)
    if reject_all:
        dv = np.abs(dv) + 1.0
    valid = np.ones((B, k), bool)
    accepted, fallback = stability_mask(dv, valid)
    assert accepted.any(axis=1).all()
    np.testing.assert_array_equal(fallback, ~(dv < 0).any(axis=1))
    if reject_all:
        assert fallback.all() and (accepted.sum(axis=1) == 1).all() and accepted[:, 0].all()
    weights = rng.dirichlet(np.ones(k), size=B) * rng.choice([1e-30, 1.0])
    fused, cluster, chosen = fuse(actions, weights, accepted, cws)
    assert np.isfinite(fused).all()
    longest = np.where(accepted, np.linalg.norm(actions, axis=2), 0.0).max(axis=1)
    assert (np.linalg.norm(fused, axis=1) <= longest * (1 + 1e-9) + 1e-12).all()  # a convex combination
    assert ((cluster >= 0) == (accepted if cws else False)).all()


@settings(SETTINGS, max_examples=80)
@given(obs=observations())
def test_a_bank_of_one_entry_still_decides_and_explains(obs):
    ckpt = _TINY["ckpt"]
    one = KnowledgeBank(ckpt.bank.dim, "exact")
    one.add(ckpt.bank.z[:1], ckpt.bank.action[:1], ckpt.bank.z_next[:1], 0)
    small = replace(ckpt, bank=one)
    dec = decide(small, small.era, obs, teacher=coverage_teacher(small.era))
    check_command(dec.command, obs.batch_size, small.era.v_max)
    assert (dec.indices[dec.indices >= 0] == 0).all()
    ctrl = ERAController(small)
    cmd, traces = ctrl.act_with_trace(obs)
    assert len(traces) == obs.batch_size
    for t in traces:
        assert not t["engaged"] or len(t["candidates"]) == 1


@SETTINGS
@given(obs=observations(max_batch=2, max_events=4), field=st.sampled_from(("events", "ego_velocity", "goal_delta")),
       bad=st.sampled_from((np.nan, np.inf, -np.inf, 10 * MAX_MAGNITUDE)))
def test_non_finite_or_unphysical_input_is_refused_by_name(obs, field, bad):
    arrays = {"events": obs.events.copy(), "ego_velocity": obs.ego_velocity.copy(), "goal_delta": obs.goal_delta.copy()}
    if field == "events":
        if not obs.mask.any():
            return
        b, k = np.argwhere(obs.mask)[0]
        arrays["events"][b, k, 4] = bad
    else:
        arrays[field][0, 1] = bad
    with pytest.raises(InputError, match=field):
        make_observation(arrays["events"], obs.mask, arrays["ego_velocity"], arrays["goal_delta"])


@pytest.mark.parametrize("events, mask, message", [
    (np.zeros((1, 2, 12)), np.ones((1, 2), bool), "events: expected shape"),
    (np.zeros((1, 2, 13)), np.ones((1, 3), bool), "mask: expected shape"),
    (np.full((1, 1, 13), 7.0), np.ones((1, 1), bool), "type code"),
    (np.ones((1, 1, 13)), np.zeros((1, 1), bool), "masked out"),
    (np.zeros((1, 1, 13)), np.full((1, 1), 2), "mask: expected booleans"),
])
def test_malformed_observations_name_the_problem(events, mask, message):
    with pytest.raises(InputError, match=message):
        make_observation(events, mask, np.zeros((1, 3)), np.ones((1, 3)))
