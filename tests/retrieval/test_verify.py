"""Verified retrieval: the forecast's check after fusion, and what it leaves alone when off."""

from dataclasses import replace

import numpy as np
import pytest

from conftest import busy_observations, needs_kernel_order
from era.controllers.era import ERAController, coverage_teacher
from era.controllers.planner import PlannerController
from era.errors import ConfigError
from era.forecast.predict import BODY_NONE, predict, score
from era.forecast.scene import scene_from_events
from era.retrieval.config import VerifyConfig
from era.retrieval.decide import decide, traces, used_entries
from era.retrieval.verify import SEARCHED, verify
from era.world.actions import speed_clip
from era.world.config import WorldConfig
from era.world.events import Observation, from_lists
from era.world.probe import engaged_observations


def _static_ahead(n=3):
    """The ego at 4 m/s toward a static 1.6 m ahead (and the goal behind it), 3 m up: flying on
    makes contact, a brake stops short."""
    ev = np.zeros((1, 13))
    ev[0, 0] = 2  # static
    ev[0, 1:4] = [1.6, 0.0, 0.0]
    ev[0, 4:7] = [-4.0, 0.0, 0.0]
    ev[0, 7:10] = [4.0, 0.0, 0.0]
    ev[0, 10:13] = [20.0, 0.0, 0.0]
    ground = np.zeros((1, 13))
    ground[0, 0] = 3
    ground[0, 1:4] = [0.0, 0.0, -3.0]
    ground[0, 4:7] = [-4.0, 0.0, 0.0]
    ground[0, 7:10] = [4.0, 0.0, 0.0]
    ground[0, 10:13] = [20.0, 0.0, 0.0]
    lists = [np.concatenate([ev, ground])] * n
    return from_lists(lists, np.tile([4.0, 0.0, 0.0], (n, 1)), np.tile([20.0, 0.0, 0.0], (n, 1)))


@pytest.mark.every_dispatch
def test_verification_off_is_the_unverified_pipeline_bit_for_bit(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    for obs in busy_observations(steps=6):
        off = decide(ckpt, replace(ckpt.era, verify=False), obs, teacher=coverage_teacher(ckpt.era))
        on = decide(ckpt, replace(ckpt.era, verify=True), obs, teacher=coverage_teacher(ckpt.era))
        assert off.verification is None and off.proposal is None
        np.testing.assert_array_equal(off.command, on.proposal)
        for name in ("indices", "weights", "accepted", "cluster", "chosen", "distances", "z"):
            np.testing.assert_array_equal(getattr(off, name), getattr(on, name))


def test_a_candidate_predicted_to_collide_never_flies_while_one_predicted_free_exists(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    cfg = replace(ckpt.era, verify=True)
    checked = 0
    for obs in [*busy_observations(steps=10), _static_ahead()]:
        dec = decide(ckpt, cfg, obs, teacher=coverage_teacher(cfg))
        ver = dec.verification
        if ver is None:
            continue
        free_local = (ver.valid & (ver.min_clearance >= 0)).any(axis=1)
        sub = from_lists([obs.events[b][obs.mask[b]] for b in dec.rows], obs.ego_velocity[dec.rows],
                         obs.goal_delta[dec.rows])
        flown = predict(scene_from_events(sub), dec.command[dec.rows][:, None], cfg.verification.planner)
        flown_free = flown.min_clearance[:, 0] >= 0
        assert (flown_free | ~free_local).all()
        local = ver.flown != SEARCHED
        np.testing.assert_array_equal(ver.commands[local, ver.flown[local]], dec.command[dec.rows][local])
        checked += len(dec.rows)
    assert checked > 20


def test_a_proposal_into_a_static_is_overridden_and_the_trace_says_why(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    obs = _static_ahead()
    ctrl = ERAController(ckpt, verify=True)
    ctrl.reset(0, obs.batch_size)
    cmd, trs = ctrl.act_with_trace(obs)
    dec = ctrl.last_decision
    nominal_hits = predict(scene_from_events(obs), dec.nominal[:, None], ckpt.era.verification.planner)
    assert (nominal_hits.min_clearance < 0).all()  # flying on to the goal would hit the static
    flown = predict(scene_from_events(obs), cmd[:, None], ckpt.era.verification.planner)
    assert (flown.min_clearance >= 0).all()
    stats = ctrl.stats()
    assert stats["verified_decisions"] == 3 and stats["candidates_scored"] >= 3 * 3
    for t in trs:
        v = t["verification"]
        assert v["command"] == t["command"] and v["candidates_scored"] >= 3
        hit = [c for c in v["candidates"] if c["predicted_contact_s"] is not None]
        assert any(c["kind"] == "nominal" for c in hit)
        assert all("contact with the static obstacle at 1.6 m" in c["passed_over"] for c in hit if not c["flown"])
    if ver := dec.verification:
        for j in np.nonzero(ver.overridden)[0]:  # what flew is what shaped the command
            assert set(used_entries(dec, j)) <= set(dec.indices[j])
    json_ready = traces(ckpt, dec, 3)
    assert json_ready[0]["verification"]["flown"] in ("proposal", "entry", "cluster", "nominal", "brake", "search")


def test_the_planner_stops_short_of_the_static():
    planner = PlannerController()
    planner.reset(0, 3)
    obs = _static_ahead()
    cmd = planner.act(obs)
    assert (predict(scene_from_events(obs), cmd[:, None], planner.config).min_clearance >= 0).all()
    assert planner.stats()["scored"] == 3 * 249


def _cluster_means(actions: np.ndarray, weights: np.ndarray, accepted: np.ndarray,
                   cluster: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each CWS cluster's weighted mean action ``[n,k,3]`` and whether it exists ``[n,k]`` (the
    fusion's rule: members of zero total weight count equally)."""
    k = cluster.shape[1]
    member = accepted[:, :, None] & (cluster[:, :, None] == np.arange(k)[None, None, :])  # [n,r,c]
    w = weights[:, :, None] * member
    total = w.sum(axis=1)  # [n,c]
    w = np.where(total[:, None, :] > 0, w, member.astype(np.float64))
    norm = w.sum(axis=1)
    means = np.einsum("nrc,nrj->ncj", w, actions) / np.maximum(norm, 1e-300)[..., None]
    return means, member.any(axis=1)


def _rule_in_numpy(obs, rows, proposal, nominal, actions, weights, accepted, cluster, config, v_max):
    """The check as the module docstring states it, on the NumPy forecast (no wide search): what
    the compiled pass must reproduce bit for bit."""
    n, k = accepted.shape
    sub = Observation(obs.events[rows], obs.mask[rows], obs.ego_velocity[rows], obs.goal_delta[rows])
    scene = scene_from_events(sub)
    means, formed = _cluster_means(actions, weights, accepted, cluster)
    cmds = speed_clip(np.concatenate([proposal[:, None], nominal[:, None] + actions, nominal[:, None] + means,
                                      nominal[:, None], np.zeros((n, 1, 3))], axis=1), min(v_max, scene.v_max))
    cmds[:, 0] = proposal
    valid = np.concatenate([np.ones((n, 1), bool), accepted, formed, np.ones((n, 2), bool)], axis=1)
    pred = predict(scene, cmds, config.planner, v_max, bodies=True)
    safety, cost = (np.where(valid, x, np.inf) for x in score(scene, pred, cmds, nominal, config.planner))
    free = valid & (pred.min_clearance >= 0.0)
    eligible = valid & (free | ~free.any(axis=1, keepdims=True))
    acceptable = eligible & (safety <= np.where(eligible, safety, np.inf).min(axis=1, keepdims=True) + config.slack)
    retrieved = np.arange(cmds.shape[1]) < 2 * k + 1
    pick = np.where(acceptable & retrieved, cost, np.inf)
    flown = np.where(np.isfinite(pick.min(axis=1)), pick.argmin(axis=1), np.where(acceptable, cost, np.inf).argmin(axis=1))
    flown = np.where(acceptable[:, 0], 0, flown)
    _, body = pred.contact()
    return {"commands": cmds, "valid": valid, "safety": safety, "cost": cost, "min_clearance": pred.min_clearance,
            "contact_body": np.where(valid, body, BODY_NONE), "flown": flown,
            "needs_search": ~(free & retrieved).any(axis=1) & ~acceptable[:, 0]}


@pytest.mark.every_dispatch
@needs_kernel_order
def test_the_compiled_check_is_the_rule_on_the_numpy_forecast_bit_for_bit():
    rng = np.random.default_rng(0)
    obs = engaged_observations(80, 2, "extreme")
    k = 5
    for slack in (1.0, 50.0):
        config = VerifyConfig(slack=slack, search_trigger="contact")  # the rule below: the search on contact only
        rows = np.sort(rng.choice(80, 60, replace=False))
        n = len(rows)
        nominal = rng.normal(0.0, 2.0, (n, 3))
        proposal = rng.normal(0.0, 3.0, (n, 3))
        actions = rng.normal(0.0, 2.5, (n, k, 3))
        weights = rng.dirichlet(np.ones(k), n) * (rng.random((n, 1)) > 0.1)  # some rows of zero weight
        accepted = rng.random((n, k)) < 0.7
        cluster = np.where(accepted, rng.integers(0, 3, (n, k)), -1)
        want = _rule_in_numpy(obs, rows, proposal, nominal, actions, weights, accepted, cluster, config, 5.0)
        got = verify(obs, rows, proposal, nominal, actions, weights, accepted, cluster, config, 5.0)
        np.testing.assert_array_equal(got.searched, want.pop("needs_search"))
        searched = got.searched
        assert searched.any() and not searched.all()
        np.testing.assert_array_equal(got.flown[searched] == SEARCHED, True)  # every such row found a free command
        want["flown"] = np.where(searched, SEARCHED, want["flown"])
        for name, value in want.items():
            np.testing.assert_array_equal(getattr(got, name), value, err_msg=name)
        assert (got.flown != 0).any() and (got.flown == 0).any()
        local = got.flown != SEARCHED
        np.testing.assert_array_equal(got.command[local], got.commands[np.arange(n), got.flown][local])


def _compiled_signatures():
    import numba

    from era.forecast import kernels
    from era.retrieval import confidence, selection
    from era.retrieval import verify as verify_module

    # each module's own kernels (one imported only to be called from inside another kernel, e.g. the motion
    # models' turned_velocity in the forecast's kernel, is compiled into its caller, not on its own)
    from era.retrieval.compiled import _decide_rows

    own = {(m.__name__, n): len(f.signatures) for m in (confidence, kernels, selection, verify_module)
           for n, f in vars(m).items()
           if isinstance(f, numba.core.registry.CPUDispatcher) and f.py_func.__module__ == m.__name__}
    return {**own, ("era.retrieval.compiled", "_decide_rows"): len(_decide_rows.signatures)}  # its helpers: inside it


@pytest.mark.parametrize("compiled", [False, True])
def test_a_controller_compiles_its_kernels_when_made_and_none_in_flight(tiny_checkpoint, compiled):
    _, ckpt, _ = tiny_checkpoint
    controller = ERAController(ckpt, verify=True, compiled=compiled)
    # _weight_row is called only from inside other kernels (compiled there); the NumPy stages never reach the pass
    skip = {("era.retrieval.selection", "_weight_row")} | (set() if compiled else {("era.retrieval.compiled",
                                                                                       "_decide_rows")})
    reachable = lambda: {k: v for k, v in _compiled_signatures().items() if k not in skip}  # noqa: E731
    made = reachable()
    assert made and all(made.values()), made  # every kernel a decision can reach, the search's and fallback's too
    for obs in busy_observations(steps=6):
        sliced = Observation(obs.events[:, ::-1], obs.mask[:, ::-1], obs.ego_velocity, obs.goal_delta)  # views
        for o in (obs, sliced, _static_ahead(2)):
            controller.reset(0, o.batch_size)
            controller.act(o)
    assert reachable() == made


def test_the_search_on_warning_runs_where_no_retrieved_candidate_keeps_out_of_warning_range(tiny_checkpoint):
    """``search_trigger="warning"``: the wide search also runs where every retrieved candidate comes within
    warning range; its command replaces the chosen one only where it is safer by more than the slack,
    and every row the search does not take flies what the contact trigger flies."""
    _, ckpt, _ = tiny_checkpoint
    contact = replace(ckpt.era, verify=True, verification=replace(ckpt.era.verification, search_trigger="contact"))
    warning = replace(contact, verification=replace(contact.verification, search_trigger="warning"))
    teacher = coverage_teacher(contact)
    newly = 0
    for obs in busy_observations(batch=8, steps=25):
        a = decide(ckpt, contact, obs, teacher=teacher)
        b = decide(ckpt, warning, obs, teacher=teacher)
        va, vb = a.verification, b.verification
        assert (vb.searched >= va.searched).all()
        new = vb.searched & ~va.searched
        newly += int(new.sum())
        k = a.accepted.shape[1]
        retrieved_clear = np.where(va.valid[:, : 2 * k + 1], va.min_clearance[:, : 2 * k + 1], -np.inf).max(axis=1)
        assert (retrieved_clear[new] < WorldConfig().warning_distance).all()
        stayed = ~(new & (vb.flown == SEARCHED))
        np.testing.assert_array_equal(b.command[b.rows[stayed]], a.command[a.rows[stayed]])
    assert newly > 0  # the scenes hold such rows: the test exercises the trigger
    with pytest.raises(ConfigError, match="search_trigger"):
        replace(contact.verification, search_trigger="always")
