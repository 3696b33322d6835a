"""The simulated world: sphere physics, spawners, scenarios, and the Gymnasium environment."""

from __future__ import annotations

import gymnasium as gym

from .env import ENV_ID, UAVAvoidEnv
from .sim import (
    FixedIntruders,
    StepOutcome,
    World,
    WorldState,
    classify,
    surface_distances,
)
from .spawners import CurriculumSpawner, ExpertSpawner, make_spawner

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="era.world.env:UAVAvoidEnv")

__all__ = [
    "ENV_ID", "CurriculumSpawner", "ExpertSpawner", "FixedIntruders", "StepOutcome", "UAVAvoidEnv", "World",
    "WorldState", "classify", "make_spawner", "surface_distances",
]
