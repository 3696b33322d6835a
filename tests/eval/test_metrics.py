from dataclasses import replace

import numpy as np
import pytest

from era.codes import COLLISION, SAFE, WARNING, is_engaged
from era.eval.config import BenchConfig
from era.eval.metrics import (
    INTERVAL_RATES,
    ROW_COLUMNS,
    EpisodeMetrics,
    block_row,
    engaged_rate,
    episode_metrics,
    rate_terms,
    step_rates,
    trajectory_quality,
)
from era.world.rollout import EpisodeRecord


def record(outcome, engaged, reached=True, seed=0):
    T = len(outcome)
    pos = np.zeros((T + 1, 3))
    pos[:, 0] = np.linspace(0, 10, T + 1)
    vel = np.tile([1.0, 0, 0], (T + 1, 1))
    return EpisodeRecord(seed=seed, start=pos[0], goal=np.array([10.0, 0, 0]), positions=pos, velocities=vel,
                         commands=vel[:-1], min_surface=np.full(T, 2.0), min_centre=np.full(T, 2.5),
                         outcome=np.array(outcome, np.int8), engaged=np.array(engaged), n_events=np.array(engaged, int),
                         decision_s=np.full(T, 1e-4), reached=reached)


def test_straight_line_has_perfect_trajectory_quality():
    q = trajectory_quality(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0.0]]), np.tile([20.0, 0, 0], (4, 1)),
                           np.array([3.0, 0, 0]), 0.05)
    assert q["goal_projection_efficiency"] == pytest.approx(1.0)
    assert q["excess_path_ratio"] == pytest.approx(0.0)
    assert q["mean_jerk"] == 0.0 and q["mean_abs_curvature"] == 0.0


def test_circle_curvature_is_one_over_radius():
    t = np.linspace(0, 2 * np.pi, 2001)
    r, w = 4.0, 0.5
    pos = np.stack([r * np.cos(w * t), r * np.sin(w * t), 0 * t], 1)
    dt = t[1] - t[0]
    vel = np.gradient(pos, dt, axis=0)
    q = trajectory_quality(pos, vel, np.array([100.0, 0, 0]), dt)
    assert q["mean_abs_curvature"] == pytest.approx(1 / r, rel=1e-2)


def test_rates_are_over_engaged_steps_and_sum_to_one():
    a = episode_metrics(record([SAFE, WARNING, SAFE, COLLISION, SAFE], [True, True, False, True, False]), 0.05)
    b = episode_metrics(record([WARNING, SAFE], [True, True], reached=False, seed=1), 0.05)
    row = block_row("vpf", "medium", [a, b])
    assert row["engaged_steps"] == 5
    assert row["success_rate"] == pytest.approx(2 / 5)
    assert row["warning_rate"] == pytest.approx(2 / 5)
    assert row["collision_rate"] == pytest.approx(1 / 5)
    assert row["success_rate"] + row["warning_rate"] + row["collision_rate"] == pytest.approx(1.0)
    assert row["goal_reach_rate"] == 0.5 and row["avg_steps"] == 3.5
    assert row["cond_episodes"] == 1 and row["cond_warning_rate"] == pytest.approx(1 / 3)
    assert row["min_clearance"] == [2.0, 2.0]
    assert row["reaction_time_ms"] == pytest.approx(0.1)


def test_nothing_to_average_gives_none_not_nan():
    a = episode_metrics(record([SAFE, SAFE], [False, False], reached=False), 0.05)
    row = block_row("vpf", "medium", [a])
    assert row["success_rate"] is None and row["cond_avg_steps"] is None and row["mean_jerk"] is None


def test_per_flight_columns():
    crash = episode_metrics(record([SAFE, COLLISION, SAFE], [True, True, True], reached=True), 0.05)
    clean = episode_metrics(record([SAFE, WARNING], [True, True], reached=True, seed=1), 0.05)
    # ran out of steps: 4 m from the goal is a deadlock, 8 m is not (5 m radius)
    near = replace(episode_metrics(record([SAFE, SAFE], [True, True], reached=False, seed=2), 0.05),
                   final_distance=4.0, min_clearance=0.5)
    far = replace(episode_metrics(record([SAFE, SAFE], [True, True], reached=False, seed=3), 0.05),
                  final_distance=8.0, min_clearance=3.0)
    row = block_row("vpf", "medium", [crash, clean, near, far], checkpoint_episodes=100)
    assert row["block"] == "medium" and row["refinement_episodes"] == 100 and row["n_episodes"] == 4
    assert "difficulty" not in row and "episodes" not in row
    assert row["crash_free_rate"] == 0.75 and row["deadlock_rate"] == 0.25 and row["goal_reach_rate"] == 0.5
    assert row["min_clearance_median"] == pytest.approx(2.0)
    assert row["min_clearance_p5"] == pytest.approx(np.percentile([2.0, 2.0, 0.5, 3.0], 5))
    wide = block_row("vpf", "medium", [crash, clean, near, far], bench=BenchConfig(deadlock_radius=10.0))
    assert wide["deadlock_rate"] == 0.5
    assert set(ROW_COLUMNS) <= set(row)
    for k in INTERVAL_RATES:
        assert f"{k}_ci95" in ROW_COLUMNS and f"{k}_ci95" in row


def test_no_intruder_ever_gives_no_clearance():
    a = replace(episode_metrics(record([SAFE, SAFE], [False, False]), 0.05), min_clearance=None)
    row = block_row("vpf", "medium", [a, replace(a, seed=1)])
    assert row["min_clearance_median"] is None and row["min_clearance_p5"] is None
    assert row["success_rate_ci95"] is None and row["crash_free_rate"] == 1.0 and row["crash_free_rate_ci95"] is None


def test_rate_terms_give_the_row_values():
    a = episode_metrics(record([SAFE, WARNING, SAFE, COLLISION, SAFE], [True, True, False, True, False]), 0.05)
    b = episode_metrics(record([WARNING, SAFE], [True, True], reached=False, seed=1), 0.05)
    row = block_row("vpf", "medium", [a, b])
    for k, (num, den) in rate_terms([a, b]).items():
        assert num.sum() / den.sum() == pytest.approx(row[k]), k
    assert EpisodeMetrics.from_dict({"method": "vpf", "block": "medium", "index": 0, **a.to_dict()}) == a


def test_collision_steps_per_flight_counts_exposure_not_a_share():
    """A flight that reaches the goal in half the steps with the same per-step collision rate
    collides half as often per flight: the per-flight figure shows it, the per-step rate cannot."""
    from era.eval.metrics import EpisodeMetrics, rate_terms
    from era.eval.stats import pooled

    def ep(steps, collisions):
        return EpisodeMetrics(seed=0, steps=steps, reached=True, final_distance=1.0, engaged_steps=steps,
                              safe_steps=steps - collisions, warning_steps=0, collision_steps=collisions,
                              min_clearance=None, reaction_time_ms=0.1, goal_projection_efficiency=None,
                              excess_path_ratio=None, mean_jerk=None, mean_abs_curvature=None)

    slow, fast = rate_terms([ep(1000, 100)] * 3), rate_terms([ep(500, 50)] * 3)
    assert pooled(*slow["collision_rate"]) == pooled(*fast["collision_rate"]) == 0.1
    assert pooled(*slow["collision_steps_per_flight"]) == 100 and pooled(*fast["collision_steps_per_flight"]) == 50


def test_engaged_steps_and_their_rates_are_defined_here():
    """An intruder in the list, or a step that was not safe, engages; the ground alone does not."""
    outcome = np.array([SAFE, SAFE, WARNING, COLLISION, SAFE, SAFE], np.int8)
    intruder = np.array([True, False, False, True, True, False])
    eng = is_engaged(intruder, outcome)
    assert eng.tolist() == [True, False, True, True, True, False]
    assert bool(is_engaged(False, WARNING)) and not bool(is_engaged(False, SAFE))
    assert step_rates(outcome, eng) == {"success_rate": 0.5, "collision_rate": 0.25, "warning_rate": 0.25}
    assert step_rates(outcome, np.zeros(6, bool)) == dict.fromkeys(("success_rate", "collision_rate", "warning_rate"))
    assert engaged_rate(3, 4) == 0.75 and engaged_rate(0, 0) is None
    rec = record(outcome, eng)
    m = episode_metrics(rec, 0.1)
    row = block_row("m", "b", [m])
    assert {k: row[k] for k in ("success_rate", "collision_rate", "warning_rate")} == step_rates(outcome, eng)


def test_a_counter_a_controller_does_not_keep_is_no_rate_not_a_zero():
    from dataclasses import replace as dc_replace

    from era.eval.metrics import _ratio

    ep = episode_metrics(record([SAFE, WARNING], [True, True]), 0.05)
    assert _ratio([dc_replace(ep, controller_stats={"plans": 10})], "scored", "plans") is None
    assert _ratio([dc_replace(ep, controller_stats={"plans": 10, "scored": 0})], "scored", "plans") == 0.0
