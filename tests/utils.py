"""Helpers shared by the tests."""

from __future__ import annotations

import numpy as np

from era.world.config import WorldConfig
from era.world.events import observe
from era.world.sim import FixedIntruders, World
from era.world.spawners.curriculum import CurriculumSpawner


def fixed(*intruders: tuple[list[float], list[float], int]) -> FixedIntruders:
    """Pinned intruders from (position, velocity, type) triples."""
    pos = np.array([p for p, _, _ in intruders], dtype=float).reshape(-1, 3)
    vel = np.array([v for _, v, _ in intruders], dtype=float).reshape(-1, 3)
    kind = np.array([k for _, _, k in intruders], dtype=np.int8)
    n = len(intruders)
    return FixedIntruders(pos, vel, kind, np.zeros(n), np.zeros(n))


def empty_world(batch_size: int = 1, **overrides) -> World:
    """A world without a spawner."""
    return World(WorldConfig(**overrides), batch_size, None)


def curriculum_observations(batch: int = 6, steps: int = 30, seed: int = 0) -> list:
    """``steps`` observation batches of a curriculum world flown at a fixed command."""
    world = World(WorldConfig(), batch, CurriculumSpawner())
    world.reset(np.random.default_rng(seed))
    out = []
    for _ in range(steps):
        world.step(np.tile([3.0, 1.0, 0.0], (batch, 1)))
        out.append(observe(world.state))
    return out
