"""Actions are residuals on a goal-directed base velocity.

``a = v_teacher − v_nominal``; the executed command is ``clip(v_nominal + a, v_max)``.
"""

from __future__ import annotations

import numpy as np

from era.world.config import NominalConfig


def speed_clip(v: np.ndarray, v_max: float) -> np.ndarray:
    """Scale each row of ``v`` [...,3] so its norm is at most ``v_max``."""
    n = np.sqrt(np.einsum("...k,...k->...", v, v))
    return v * np.minimum(1.0, v_max / np.maximum(n, 1e-12))[..., None]


def nominal_velocity(goal_delta: np.ndarray, config: NominalConfig) -> np.ndarray:
    """Free-space command [B,3]: ``gain · unit(Δg)``, shrinking linearly inside the slowdown radius."""
    g = np.asarray(goal_delta, dtype=np.float64)
    dist = np.sqrt(np.einsum("...k,...k->...", g, g))
    scale = config.gain * np.minimum(1.0, dist / config.slowdown_radius) / np.maximum(dist, 1e-9)
    return g * scale[..., None]
