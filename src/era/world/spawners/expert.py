"""The expert family (``expert``): up to ``max_active`` intruders ahead of the ego on intercept courses,
the demonstrations' traffic. Spawns keep to the world's altitude band: one below the floor
(above a ceiling) comes from the mirrored elevation, as far away."""

from __future__ import annotations

import numpy as np

from era.codes import STATIC
from era.world.geometry import norm, unit
from era.world.sim import World
from era.world.spawners.common import Family, bird_params, check_capacity, fill_slots, heading_basis, rotate
from era.world.spawners.config import ExpertSpawnerConfig


class ExpertSpawner:
    """Up to ``max_active`` intruders ahead of the ego, spawned 7–12 m away on intercept courses,
    respawned once passed."""

    def __init__(self, config: ExpertSpawnerConfig | None = None):
        self.config = config or ExpertSpawnerConfig()

    def reset(self, world: World, rng: np.random.Generator) -> None:
        check_capacity(world.config, self.config.max_active, "max_active")
        self.update(world, rng)

    def update(self, world: World, rng: np.random.Generator) -> None:
        cfg, s = self.config, world.state
        g = unit(s.goal - s.ego_pos)
        rel = s.intr_pos - s.ego_pos[:, None, :]
        along = np.einsum("bmk,bk->bm", rel, g)
        dist = norm(rel)
        passed = s.active & ~s.pinned & ((along < -cfg.pass_margin) | (dist > cfg.despawn_distance))
        if passed.any():
            world.despawn(passed)
        count = (s.active & ~s.pinned).sum(axis=1)
        need = np.maximum(cfg.max_active - count, 0) * ~s.reached
        b, m, _ = fill_slots(world, need)
        n = len(b)
        if n == 0:
            return
        f, left, up = heading_basis(g[b])
        cone = np.deg2rad(cfg.cone_deg)
        direction = rotate(f, left, up, rng.uniform(-cone, cone, n), rng.uniform(-cone / 3, cone / 3, n))
        pos = s.ego_pos[b] + direction * rng.uniform(*cfg.spawn_distance, size=n)[:, None]
        kind = rng.choice(3, size=n, p=cfg.type_probs).astype(np.int8)
        lo, hi = world.altitude_band(kind)
        # a spawn below the floor (above a ceiling) comes from the mirrored elevation: as far away
        below = (pos[:, 2] < lo) | (pos[:, 2] > hi)
        pos[below, 2] = 2.0 * s.ego_pos[b[below], 2] - pos[below, 2]
        pos[:, 2] = np.clip(pos[:, 2], lo, hi)  # an ego itself out of the band
        speed = rng.uniform(*cfg.speed, size=n)
        # intercept: aim where the ego will be when the intruder covers the gap, plus noise
        gap = norm(pos - s.ego_pos[b])
        ego_speed = norm(s.ego_vel[b])
        t_meet = gap / np.maximum(speed + ego_speed, 1e-6)
        aim = s.ego_pos[b] + s.ego_vel[b] * t_meet[:, None] + rng.normal(0.0, cfg.aim_noise, (n, 3))
        aim[:, 2] = np.clip(aim[:, 2], lo, hi)  # never aimed into the ground
        vel = unit(aim - pos) * speed[:, None]
        vel[kind == STATIC] = 0.0
        amp, freq, phase = bird_params(rng, kind, cfg.bird_amplitude, cfg.bird_frequency)
        world.spawn(b, m, pos, vel, kind, amp, freq, phase)


#: ``expert``: not a benchmark block (the demonstrations' traffic, not a test of avoidance).
FAMILY = Family(("expert",), lambda name, difficulty, config: ExpertSpawner(config), block=False)
