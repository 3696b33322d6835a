"""Seeded episode goals: the one place a goal is drawn, for the benchmark, refinement
and the demonstration set alike, so that every stage flies the same goal for the same name."""

from __future__ import annotations

import numpy as np

from era.seeding import derive_seed
from era.world.config import GoalSamplingConfig, WorldConfig


def sample_goal(goals: GoalSamplingConfig, world: WorldConfig, seed: int, block: str, index: int) -> np.ndarray:
    """The seeded goal of episode ``index`` of ``block`` (m, shape [3]): the world's default goal
    rotated about its start by a uniform yaw in ``±goals.yaw_deg`` and jittered in altitude by a
    uniform ``±goals.altitude_jitter``; drawn from ``derive_seed(seed, block, index, "goal")``."""
    rng = np.random.default_rng(derive_seed(seed, block, index, "goal"))
    start, goal = np.asarray(world.start), np.asarray(world.goal)
    yaw = np.deg2rad(rng.uniform(-goals.yaw_deg, goals.yaw_deg))
    d = goal - start
    c, s = np.cos(yaw), np.sin(yaw)
    rotated = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
    return start + rotated + np.array([0.0, 0.0, rng.uniform(-goals.altitude_jitter, goals.altitude_jitter)])
