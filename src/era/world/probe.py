"""Real, non-empty event lists without a controller: a batch of curriculum worlds flown at one
constant command until every environment sees something (what ``era latency`` times decisions on,
and what the retrieval index is checked against), and one fixed event list that a controller
decides on once when it is made (:func:`warm_up_observation`)."""

from __future__ import annotations

import numpy as np

from era.world.config import WorldConfig
from era.world.events import Observation, from_lists, observe
from era.world.sim import World
from era.world.spawners.config import CurriculumConfig
from era.world.spawners.curriculum import CurriculumSpawner

#: The command the probe worlds fly (m/s): forward, a little left and up, into the traffic.
PROBE_COMMAND = (3.0, 1.2, 0.2)


def engaged_observations(batch: int, seed: int = 0, block: str = "extreme", steps: int = 40) -> Observation:
    """A batch of real, non-empty event lists from the benchmark's curriculum profile ``block``
    (worlds reset with ``seed`` and flown at :data:`PROBE_COMMAND` for up to ``steps`` steps)."""
    world = World(WorldConfig(), batch, CurriculumSpawner(CurriculumConfig(profile=block)))
    world.reset(np.random.default_rng(seed))
    obs = observe(world.state)
    for _ in range(steps):
        world.step(np.tile(PROBE_COMMAND, (batch, 1)))
        obs = observe(world.state)
        if obs.mask.any(axis=1).all():
            break
    return obs


def warm_up_observation() -> Observation:
    """One engaged event list (a drone 3 m ahead closing at 4 m/s, the ground 2 m below, the goal
    20 m on): a decision on it runs every compiled kernel, so a controller that decides on it when
    made compiles them (or loads them from numba's cache) then, not in its first decision in flight."""
    ego, goal = np.array([3.0, 0.0, 0.0]), np.array([20.0, 0.0, 0.0])
    drone = np.concatenate([[0.0], [3.0, 0.2, 0.1], [-4.0, 0.0, 0.0], ego, goal])
    ground = np.concatenate([[3.0], [0.0, 0.0, -2.0], -ego, ego, goal])
    return from_lists([np.stack([drone, ground])], ego[None], goal[None])
