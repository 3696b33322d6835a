"""The pursuit family (block ``pursuit``): the curriculum's traffic, a few of whose drones chase the
ego, where a constant-velocity forecast from the event list is wrong (it sees a pursuer's velocity
now, not that it turns after the ego).

While an environment's episode has fewer than ``pursuers`` pursuers, each new drone becomes one with
chance ``share``: from then on it turns toward the ego's position after every step, by at most
``max_turn_rate_deg``·dt, at a constant speed drawn as a fraction of the ego's ``v_max``
(:func:`era.world.state.pursue`). The privileged oracle predicts it exactly, along each candidate's
path. The curriculum retires a pursuer as it retires any intruder (its age, or its distance while
receding).
"""

from __future__ import annotations

import numpy as np

from era.codes import DRONE
from era.world.sim import World
from era.world.spawners.common import Family
from era.world.spawners.config import CurriculumConfig, PursuitConfig
from era.world.spawners.curriculum import CurriculumSpawner


class PursuitSpawner:
    """The curriculum's traffic with up to ``pursuers`` chasing drones per episode."""

    def __init__(self, config: PursuitConfig | None = None, difficulty: float | None = None):
        self.config = config or PursuitConfig()
        self.traffic = CurriculumSpawner(CurriculumConfig(profile=self.config.profile), difficulty)
        self._count: np.ndarray | None = None

    def reset(self, world: World, rng: np.random.Generator) -> None:
        self._count = np.zeros(world.batch_size, np.int64)
        self.traffic.reset(world, rng)
        self._recruit(world, rng)

    def update(self, world: World, rng: np.random.Generator) -> None:
        self.traffic.update(world, rng)
        self._recruit(world, rng)

    def _recruit(self, world: World, rng: np.random.Generator) -> None:
        """Each drone new since the last call becomes a pursuer with chance ``share`` while its
        environment has room for one."""
        s, cfg = world.state, self.config
        drone = s.active & ~s.pinned & (s.intr_type == DRONE)
        new = drone & (s.intr_age == 0.0)
        if not new.any():
            return
        b, m = np.nonzero(new)
        pick = rng.random(len(b)) < cfg.share
        rank = np.zeros(len(b), np.int64)  # the order of this call's picks within their environment
        for_env = b[pick]
        rank[pick] = np.arange(pick.sum()) - np.searchsorted(for_env, for_env)
        take = pick & (self._count[b] + rank < cfg.pursuers)
        speed = rng.uniform(*cfg.speed_fraction, len(b)) * world.config.v_max
        b, m, speed = b[take], m[take], speed[take]
        np.add.at(self._count, b, 1)
        world.pursue(b, m, np.deg2rad(cfg.max_turn_rate_deg), speed)


def make(name: str, difficulty: float | None = None, config: PursuitConfig | None = None) -> PursuitSpawner:
    """The pursuit block from ``config`` (default: the default)."""
    return PursuitSpawner(config, difficulty)


FAMILY = Family(("pursuit",), make)
