"""The adversarial curriculum's schedule, shared by online refinement and PPO: how hard
the next episode is, from the steps flown so far and the recent success, and which profile (and so
how many intruders) that difficulty flies."""

from __future__ import annotations

import math

import numpy as np

from era.train.refine.config import RefineConfig
from era.world.spawners.config import PROFILES


def difficulty(cfg: RefineConfig, total_steps: int, recent_success: float) -> float:
    """``clip(base + gain·sigmoid(sharpness·(steps/ramp − 0.5)) + success_gain·recent, 0, 1)``."""
    progress = 1.0 / (1.0 + math.exp(-cfg.schedule_sharpness * (total_steps / cfg.ramp_steps - 0.5)))
    return float(min(1.0, max(0.0, cfg.difficulty_base + cfg.difficulty_gain * progress
                              + cfg.success_gain * recent_success)))


def profile_for(cfg: RefineConfig, d: float) -> str:
    """The curriculum profile (and so the active intruder count) of difficulty ``d``."""
    names = list(PROFILES)
    return names[int(np.searchsorted(np.asarray(cfg.profile_edges), d, side="right"))]
