"""World throughput: env-steps per second of the vectorised simulator (``era bench-world``)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..actions import nominal_velocity
from ..config import CurriculumConfig, EventConfig, NominalConfig, WorldConfig
from ..events import observe
from ..world.sim import World
from ..world.spawners import CurriculumSpawner


@dataclass(frozen=True)
class WorldSpeed:
    batch_size: int
    intruders: int
    steps: int
    world_steps_per_s: float
    """Env-steps/s of world + spawner alone."""
    with_events_steps_per_s: float
    """Env-steps/s including event extraction every step."""


def measure(batch_size: int, intruders: int = 22, steps: int = 400, seed: int = 0) -> WorldSpeed:
    """Time ``steps`` steps of B environments under the curriculum spawner with ``intruders`` active,
    flying their nominal velocity (no controller in the loop)."""
    world = World(WorldConfig(), batch_size, CurriculumSpawner(CurriculumConfig(profile="extreme", active=intruders)))
    nominal, events = NominalConfig(), EventConfig()
    rates = []
    for with_events in (False, True):
        world.reset(np.random.default_rng(seed))
        for _ in range(20):  # warm-up, and let the spawner fill the slots
            world.step(nominal_velocity(world.state.goal - world.state.ego_pos, nominal))
        tic = time.perf_counter()
        for _ in range(steps):
            s = world.state
            if with_events:
                observe(s, events)
            world.step(nominal_velocity(s.goal - s.ego_pos, nominal))
        rates.append(batch_size * steps / (time.perf_counter() - tic))
    return WorldSpeed(batch_size, intruders, steps, rates[0], rates[1])
