"""Per-step reward shaping, shared by the Gymnasium env and online refinement."""

from __future__ import annotations

import numpy as np

from era.codes import COLLISION, WARNING
from era.world.config import RewardConfig


def step_reward(outcome: np.ndarray, min_surface: np.ndarray, progress: np.ndarray, engaged: np.ndarray,
                newly_reached: np.ndarray, config: RewardConfig) -> np.ndarray:
    """Reward [B] of one step.

    Safe steps earn ``progress_gain · Δ(goal distance)`` (``progress`` = decrease of the goal
    distance, m), plus ``clear_bonus`` when nothing is in range; a warning step costs
    ``(1 − s)²`` (s: surface distance), a collision step ``collision_penalty``; reaching the
    goal adds ``goal_bonus``.
    """
    s = np.where(np.isfinite(min_surface), min_surface, 0.0)
    r = np.where(outcome == COLLISION, -config.collision_penalty,
                 np.where(outcome == WARNING, -((1.0 - s) ** 2), config.progress_gain * progress))
    r = r + np.where(engaged, 0.0, config.clear_bonus)
    return r + np.where(newly_reached, config.goal_bonus, 0.0)
