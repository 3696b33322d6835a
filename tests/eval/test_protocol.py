import json

import numpy as np
import pytest

from era.errors import InputError, UnknownNameError
from era.eval.config import BenchConfig
from era.eval.protocol import run_benchmark, sample_goal
from era.eval.report import format_table, write_results
from era.world.scenario import load_scenario, parse_scenario

TINY = BenchConfig(episodes=2, max_steps=150, workers=1)


@pytest.fixture(scope="module")
def tiny_result():
    return run_benchmark(["vpf"], TINY, progress=False)


def test_rows_carry_the_columns_and_rates_sum_to_one(tiny_result):
    rows = tiny_result.rows
    assert [r["block"] for r in rows] == ["medium", "extreme"]
    for r in rows:
        assert r["method"] == "vpf" and r["n_episodes"] == 2 and r["bank_size"] is None
        assert r["success_rate"] + r["warning_rate"] + r["collision_rate"] == pytest.approx(1.0)
        assert len(r["min_clearance"]) == 2 and r["reaction_time_ms"] > 0
    assert len(tiny_result.episodes) == 4


def test_same_seed_same_rows_whatever_the_worker_count(tiny_result):
    again = run_benchmark(["vpf"], BenchConfig(episodes=2, max_steps=150, workers=2), progress=False)

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "reaction_time_ms"} for r in rows]

    assert strip(again.rows) == strip(tiny_result.rows)


def test_goals_are_seeded_rotations_of_the_default():
    cfg = BenchConfig()
    g = [sample_goal(cfg, "medium", i) for i in range(20)]
    assert np.array_equal(g[3], sample_goal(cfg, "medium", 3))
    d = np.array(g) - np.array(cfg.world.start)
    base = np.array(cfg.world.goal) - np.array(cfg.world.start)
    np.testing.assert_allclose(np.linalg.norm(d[:, :2], axis=1), np.linalg.norm(base[:2]))
    yaw = np.degrees(np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(base[1], base[0]))
    assert np.all(np.abs(yaw) <= 30 + 1e-9) and np.all(np.abs(d[:, 2] - base[2]) <= 2 + 1e-9)


def test_results_files(tiny_result, tmp_path):
    write_results(tiny_result, tmp_path)
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["rows"][0]["method"] == "vpf"
    header = (tmp_path / "results.csv").read_text().splitlines()[0].split(",")
    assert header[:16] == ["method", "refinement_episodes", "block", "n_episodes", "success_rate", "success_rate_ci95",
                           "collision_rate", "collision_rate_ci95", "warning_rate", "warning_rate_ci95",
                           "goal_reach_rate", "goal_reach_rate_ci95", "avg_steps", "avg_final_distance",
                           "reaction_time_ms", "bank_size"]
    assert (tmp_path / "results.png").read_bytes()[:4] == b"\x89PNG"
    assert "== medium ==" in format_table(tiny_result.rows)


def test_scenario_runs_a_user_encounter(tmp_path):
    path = tmp_path / "headon.json"
    path.write_text(json.dumps({"start": [0, 0, 1.5], "goal": [30, 0, 1.5], "steps": 400, "intruders": [
        {"type": "drone", "position": [15, 0, 1.5], "velocity": [-2, 0, 0]},
        {"type": "bird", "position": [25, 3, 1.5], "velocity": [0, -1, 0], "amplitude": 0.5, "frequency": 0.5},
        {"type": "static", "position": [10, -2, 1.5]}]}))
    result = run_benchmark(["vpf"], BenchConfig(episodes=1, workers=1), scenario=load_scenario(path), progress=False)
    (row,) = result.rows
    assert row["block"] == "scenario:headon" and row["goal_reach_rate"] == 1.0
    assert row["min_clearance"][0] > 0


@pytest.mark.parametrize("data, message", [
    ({"goal": [1, 2, 3], "intruders": []}, "missing field 'start'"),
    ({"start": [0, 0], "goal": [1, 2, 3], "intruders": []}, "start: expected"),
    ({"start": [0, 0, 0], "goal": [1, 2, "x"], "intruders": []}, "goal: expected"),
    ({"start": [0, 0, 0], "goal": [1, 2, 3], "intruders": [{"type": "plane", "position": [1, 1, 1]}]},
     r"intruders\[0\].type"),
    ({"start": [0, 0, 0], "goal": [1, 2, 3], "intruders": [{"type": "drone"}]}, "missing field 'position'"),
    ({"start": [0, 0, 0], "goal": [1, 2, 3], "intruders": [{"type": "static", "position": [1, 1, 1],
                                                             "velocity": [1, 0, 0]}]}, "static intruder"),
    ({"start": [0, 0, 0], "goal": [1, 2, 3], "intruders": [], "steps": -4}, "steps: expected"),
    ({"start": [0, 0, 0], "goal": [1, 2, 3], "intruders": [], "spawner": "hell"}, "spawner: expected"),
    ({"start": [0, 0, 0], "goal": [1, 2, 3], "intruders": [], "wind": 3}, "unknown field"),
])
def test_bad_scenarios_name_the_field(data, message):
    with pytest.raises(InputError, match=message):
        parse_scenario(data)


def test_unknown_method_and_bad_config():
    with pytest.raises(UnknownNameError, match="unknown method 'dqn'"):
        run_benchmark(["dqn"], TINY, progress=False)
    from era.errors import ConfigError

    with pytest.raises(ConfigError, match="blocks"):
        BenchConfig(blocks=("medium", "apocalypse"))
    with pytest.raises(InputError, match="methods"):
        run_benchmark([], TINY, progress=False)
