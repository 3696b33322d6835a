import json
from dataclasses import replace

import numpy as np
import pytest

from conftest import busy_observations
from era.controllers.era import ERAController, coverage_teacher
from era.retrieval.decide import decide
from era.world.actions import nominal_velocity
from era.world.events import from_lists


def test_empty_event_list_flies_nominal_without_retrieval(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    obs = from_lists([np.zeros((0, 13))] * 2, np.zeros((2, 3)), np.array([[10.0, 0, 0], [0, 20.0, 0]]))
    ctrl = ERAController(ckpt)
    ctrl.reset(0, 2)
    cmd, traces = ctrl.act_with_trace(obs)
    np.testing.assert_allclose(cmd, nominal_velocity(obs.goal_delta, ckpt.era.nominal))
    assert ctrl.stats()["retrievals"] == 0 and traces[0]["engaged"] is False and traces[0]["candidates"] == []


def test_decision_follows_the_pipeline_and_the_trace_explains_it(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    obs = [o for o in busy_observations() if o.mask.any(axis=1).all()][0]
    ctrl = ERAController(ckpt, verify=False)  # the paper's pipeline; the check after it: tests/retrieval/test_verify.py
    ctrl.reset(0, obs.batch_size)
    cmd, traces = ctrl.act_with_trace(obs)
    assert np.isfinite(cmd).all() and np.all(np.linalg.norm(cmd, axis=1) <= ckpt.era.v_max + 1e-9)
    retrieved = decide(ckpt, replace(ckpt.era, confidence_fallback=False, verify=False), obs,
                       teacher=coverage_teacher(ckpt.era))
    for b, t in enumerate(traces):
        assert t["engaged"] and len(t["candidates"]) == ckpt.era.k
        w = [c["weight"] for c in t["candidates"]]
        assert sum(w) == pytest.approx(1.0, abs=1e-6)
        d = [c["distance"] for c in t["candidates"]]
        assert d == sorted(d)
        for c in t["candidates"]:
            assert c["source"] == "expert" and c["accepted"] == (c["delta_v"] < 0 or t["forced_nearest"])
            assert not c["gated"]  # ERA-0: every reliability is 1
            np.testing.assert_allclose(c["action"], ckpt.bank.action[c["index"]])
        acc = [c for c in t["candidates"] if c["accepted"] and c["cluster"] == t["chosen_cluster"]]
        fused = sum(np.array(c["action"]) * c["weight"] for c in acc) / sum(c["weight"] for c in acc)
        np.testing.assert_allclose(retrieved.residual[b], fused, rtol=1e-5, atol=1e-6)
        assert 0.0 <= t["confidence"] <= 1.0
        if t["coverage_fallback_reason"] is None:  # the retrieved action flies
            assert t["confidence"] >= ckpt.calibration.threshold and t["coverage_fallback_command"] is None
            np.testing.assert_allclose(t["residual"], fused, rtol=1e-5, atol=1e-6)
            assert sum(c["used_weight"] for c in t["candidates"]) == pytest.approx(1.0)
        else:  # the coverage fallback flies instead, and says so
            assert t["coverage_fallback_reason"] in ("low-confidence", "out-of-range")
            assert t["confidence"] < ckpt.calibration.threshold and (t["confidence"] == 0) >= (
                t["coverage_fallback_reason"] == "out-of-range")
            assert t["coverage_fallback_command"] in ("vpf", "brake") and not any(c["used"] for c in t["candidates"])
        np.testing.assert_allclose(t["command"], cmd[b])
    json.dumps(traces)  # traces are plain JSON
