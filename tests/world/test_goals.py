"""Seeded episode goals (era.world.goals): one draw for the benchmark, refinement and the data set."""

import numpy as np

from era.eval.config import BenchConfig
from era.eval.protocol import sample_goal as bench_goal
from era.world.config import GoalSamplingConfig, WorldConfig
from era.world.goals import sample_goal


def test_the_benchmark_draws_its_goals_here():
    cfg = BenchConfig(seed=7)
    for block, i in (("medium", 0), ("extreme", 3), ("refine", 11), ("dataset/medium", 2)):
        np.testing.assert_array_equal(bench_goal(cfg, block, i), sample_goal(cfg.goals, cfg.world, 7, block, i))


def test_goals_are_seeded_and_stay_within_the_yaw_and_altitude_bounds():
    world, goals = WorldConfig(), GoalSamplingConfig(yaw_deg=20.0, altitude_jitter=1.0)
    g = np.array([sample_goal(goals, world, 0, "medium", i) for i in range(50)])
    np.testing.assert_array_equal(g[4], sample_goal(goals, world, 0, "medium", 4))
    assert len({tuple(x) for x in g}) == 50
    start, default = np.asarray(world.start), np.asarray(world.goal)
    d0, d = default - start, g - start
    np.testing.assert_allclose(np.linalg.norm(d[:, :2], axis=1), np.linalg.norm(d0[:2]))
    yaw = np.degrees(np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(d0[1], d0[0]))
    assert np.all(np.abs((yaw + 180) % 360 - 180) <= 20.0 + 1e-9)
    assert np.all(np.abs(d[:, 2] - d0[2]) <= 1.0)


def test_no_jitter_gives_the_default_goal():
    world = WorldConfig()
    np.testing.assert_allclose(sample_goal(GoalSamplingConfig(0.0, 0.0), world, 3, "hard", 9), world.goal)
