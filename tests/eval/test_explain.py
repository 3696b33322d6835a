"""``era explain``: steps where something happened, weights after the filter, scenarios, the ground."""

from __future__ import annotations

import json

import numpy as np

from era.cli.main import main
from era.codes import COLLISION, SAFE, WARNING
from era.eval.explain import TYPE_NAMES, choose_steps, format_step, step_reasons
from era.world.rollout import EpisodeRecord


def synthetic(T: int = 40) -> EpisodeRecord:
    """Warnings at steps 5-8 (closest at 7), a forced nearest at 12, a collision at 20, a rejection at 25."""
    outcome = np.full(T, SAFE, np.int8)
    outcome[5:9] = WARNING
    outcome[20] = COLLISION
    surface = np.full(T, 3.0)
    surface[5:9] = [0.9, 0.6, 0.4, 0.7]
    surface[20] = -0.1
    cand = lambda acc: {"accepted": acc}  # noqa: E731
    traces = [{"engaged": True, "forced_nearest": False, "candidates": [cand(True)] * 3} for _ in range(T)]
    traces[12] = {"engaged": True, "forced_nearest": True, "candidates": [cand(True), cand(False)]}
    traces[25] = {"engaged": True, "forced_nearest": False, "candidates": [cand(True), cand(False)]}
    z = np.zeros((T + 1, 3))
    return EpisodeRecord(0, z[0], z[0], z, z, z[:-1], surface, surface + 0.5, outcome, np.ones(T, bool),
                         np.ones(T, np.int64), np.zeros(T), False, [], traces)


def test_steps_where_something_happened_are_ranked_and_picked():
    rec = synthetic()
    why = step_reasons(rec)
    assert why[7] == ["warning"] and why[12] == ["forced-nearest"] and why[20] == ["collision"] and why[25] == ["rejection"]
    assert choose_steps(rec, 1) == [20]  # a collision first
    assert choose_steps(rec, 3) == [7, 12, 20]  # one of each kind; a run of warnings at its closest call
    assert choose_steps(rec, 4) == [7, 12, 20, 25]
    six = choose_steps(rec, 6)
    assert len(six) == 6 and {7, 12, 20, 25} <= set(six) and six == sorted(six)  # engaged steps fill in


def test_every_event_type_has_a_name():
    from era.codes import EVENT_TYPES

    assert set(TYPE_NAMES) == set(EVENT_TYPES) and TYPE_NAMES[3] == "ground"


def test_explain_a_scenario_near_the_ground(tiny_checkpoint, tmp_path, capsys):
    scenario = tmp_path / "low.json"
    scenario.write_text(json.dumps({
        "start": [0, 0, 1.0], "goal": [25, 0, 1.0], "steps": 200,
        "intruders": [{"type": "drone", "position": [12, 0.2, 1.0], "velocity": [-2, 0, 0]},
                      {"type": "static", "position": [6, -1, 0.3]}]}))
    out = tmp_path / "x"
    assert main(["explain", "--checkpoint", str(tiny_checkpoint[0]), "--scenario", str(scenario),
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "of scenario" in text and "ground" in text  # the ground (type 3) is named, not a KeyError
    data = json.loads((out / "explain.json").read_text())
    assert data["meta"]["scenario"] == str(scenario) and data["recording"] == "recording.npz"
    assert {"explain.json", "explain.png", "recording.npz", "replay.html"} <= {p.name for p in out.iterdir()}
    for item in data["steps"]:
        cands = item["trace"].get("candidates", [])
        if item["trace"].get("coverage_fallback_reason"):  # the coverage fallback flew: no stored maneuver was used
            assert item["trace"]["coverage_fallback_command"] in ("vpf", "brake") and not any(c["used"] for c in cands)
        elif cands:
            used = [c["used_weight"] for c in cands if c["used"]]
            assert abs(sum(used) - 1) < 1e-9 and all(c["used_weight"] == 0 for c in cands if not c["used"])
            resid = np.sum([np.array(c["action"]) * c["used_weight"] for c in cands], axis=0)
            np.testing.assert_allclose(resid, item["trace"]["residual"], atol=1e-9)
        assert isinstance(item["why"], list)
    assert any(e["type"] == "ground" for item in data["steps"] for e in item["events"])
    from era.eval.recording import Recording

    rec = Recording.load(out / "recording.npz")
    assert rec.meta["block"].startswith("scenario:") and rec.steps == data["episode"]["steps"]


def test_format_step_reads_the_trace():
    item = {"step": 3, "outcome": "warning", "min_surface_distance": 0.5, "why": ["warning", "rejection"],
            "events": [{"type": "ground", "rel_pos": [0, 0, -1.0], "rel_vel": [0, 0, 0]}],
            "trace": {"engaged": True, "latent_energy": 1.0, "chosen_cluster": 0, "forced_nearest": False,
                      "nominal": [1, 0, 0], "residual": [0, 1, 0], "command": [1, 1, 0],
                      "candidates": [{"index": 1, "source": "expert", "episode": 0, "step": 4, "distance": 0.1,
                                      "weight": 0.7, "used_weight": 1.0, "used": True, "delta_v": -0.1,
                                      "accepted": True, "cluster": 0, "action": [0, 1, 0]},
                                     {"index": 2, "source": "expert", "episode": 0, "step": 5, "distance": 0.2,
                                      "weight": 0.3, "used_weight": 0.0, "used": False, "delta_v": 0.2,
                                      "accepted": False, "cluster": -1, "action": [1, 0, 0]}]}}
    text = format_step(item)
    assert "[warning, rejection]" in text and "ground" in text and "w used" in text and "1.000" in text


def test_format_step_says_why_the_forecast_passed_an_entry_over():
    cand = {"index": 7, "source": "expert", "episode": 0, "step": 4, "distance": 0.1, "weight": 1.0, "used_weight": 1.0,
            "used": True, "delta_v": -0.1, "accepted": True, "cluster": 0, "action": [0, 1, 0],
            "passed_over": "contact with the drone at 3.1 m in 0.60 s"}
    trace = {"engaged": True, "latent_energy": 1.0, "chosen_cluster": 0, "forced_nearest": False, "candidates": [cand],
             "verification": {"flown": "nominal", "flown_slot": 0, "candidates_scored": 5, "unsafe_proposal": True}}
    text = format_step({"step": 1, "outcome": "safe", "min_surface_distance": 2.0, "events": [], "trace": trace})
    assert "forecast check: nominal flew (5 candidates scored; the fused action was predicted to make contact)" in text
    assert "entry 7 (rank 0) passed over: contact with the drone at 3.1 m in 0.60 s" in text


def test_a_tracked_planners_steps_say_what_its_world_model_believed():
    """Each believed body's track, model (a bird's sway with its frequency and amplitude) and uncertainty."""
    from era.controllers.registry import make_controller
    from era.eval.config import BenchConfig
    from era.eval.explain import explain_episode

    ex = explain_episode(make_controller("planner"), BenchConfig(seed=8191, max_steps=150), "medium", 0,
                         n_steps=3)
    believed = [w for t in ex.steps for w in ex.step(t)["trace"]["world_model"]]
    assert believed and {"type", "track", "model", "radius", "growth", "coasting", "path", "path_radius"} <= set(believed[0])
    assert all(len(w["path"]) == len(w["path_radius"]) == 6 for w in believed)
    text = "\n".join(format_step(ex.step(t)) for t in ex.steps)
    assert "world model:" in text and "uncertainty" in text
