"""World throughput: env-steps per second of the vectorised simulator (``era bench-world``)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from era.world.actions import nominal_velocity
from era.world.config import EventConfig, NominalConfig, WorldConfig
from era.world.events import observe
from era.world.perception import make_perception
from era.world.sim import World
from era.world.spawners.config import CurriculumConfig
from era.world.spawners.curriculum import CurriculumSpawner


@dataclass(frozen=True)
class WorldSpeed:
    batch_size: int
    intruders: int
    steps: int
    world_steps_per_s: float
    """Env-steps/s of world + spawner alone."""
    with_events_steps_per_s: float
    """Env-steps/s including event extraction every step (through the perception model, if any)."""
    dynamics: str = "point"
    """The ego's motion model (``WorldConfig.dynamics``)."""
    perception: str = "clean"
    """The perception preset the events went through (``PERCEPTION_PRESETS``)."""


def measure(batch_size: int, intruders: int = 22, steps: int = 400, seed: int = 0, dynamics: str = "point",
            perception: str = "clean") -> WorldSpeed:
    """Time ``steps`` steps of B environments under the curriculum spawner with ``intruders`` active,
    flying their nominal velocity (no controller in the loop), with the ego's ``dynamics`` and, in
    the event-extraction run, the events seen through the ``perception`` preset."""
    world = World(WorldConfig(dynamics=dynamics), batch_size,
                  CurriculumSpawner(CurriculumConfig(profile="extreme", active=intruders)))
    nominal, events = NominalConfig(), EventConfig()
    sensor = make_perception(perception)
    if sensor is not None:
        sensor.reset(seed)
    rates = []
    for with_events in (False, True):
        world.reset(np.random.default_rng(seed))
        for _ in range(20):  # warm-up, and let the spawner fill the slots
            world.step(nominal_velocity(world.state.goal - world.state.ego_pos, nominal))
        tic = time.perf_counter()
        for _ in range(steps):
            s = world.state
            if with_events:
                observe(s if sensor is None else sensor.perceive(s), events)
            world.step(nominal_velocity(s.goal - s.ego_pos, nominal))
        rates.append(batch_size * steps / (time.perf_counter() - tic))
    return WorldSpeed(batch_size, intruders, steps, rates[0], rates[1], dynamics, perception)
