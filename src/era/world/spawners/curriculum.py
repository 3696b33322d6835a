"""The curriculum family (blocks ``easy`` … ``extreme``, the profiles of ``PROFILES``): the adversarial
curriculum: persistent density in four encounter modes, its difficulty set per profile."""

from __future__ import annotations

import numpy as np

from era.codes import BIRD, STATIC
from era.config import replace
from era.errors import ConfigError
from era.world.geometry import cross, dot, norm, unit
from era.world.sim import World
from era.world.spawners.common import UP, Family, bird_params, check_capacity, fill_slots, heading_basis, rotate
from era.world.spawners.config import PROFILES, CurriculumConfig

#: ``intr_mode`` codes of the encounter modes (``ENCOUNTER_MODES`` names them).
COLLISION_COURSE, NEAR_MISS, CROSSING, MULTI_CONFLICT = range(4)


class CurriculumSpawner:
    """The adversarial curriculum: persistent density, four encounter modes.

    Every encounter aims at where the ego will be after a time to collision ``T``: a
    collision-course intruder passes through that point, a near-miss one misses it by an
    intended surface clearance ``c`` measured perpendicular to the relative velocity (so the
    closest approach happens at ``T``), a crossing one comes from the side and passes ahead of
    or behind the ego by ``c``, and a multi-conflict encounter sends 2–3 intruders there at
    once. Difficulty ``d`` interpolates ``T`` and ``c`` linearly between their endpoints.
    Each spawned slot records its mode, ``T`` and ``c`` in the world state.

    The straight path up to the closest approach stays above the floor (below a ceiling): a
    near-miss offset that would dip under it is taken on the opposite side, an approach from below
    comes from the mirrored pitch instead, or else level. Only when the ego itself is predicted
    below the floor is the meeting point lifted to it (then ``T`` and ``c`` are not realised
    exactly); statics whose spot would sink into the ground take the mirrored vertical offset.
    """

    def __init__(self, config: CurriculumConfig | None = None, difficulty: float | None = None):
        self.config = config or CurriculumConfig()
        self.difficulty = self.config.default_difficulty if difficulty is None else float(difficulty)
        if not 0.0 <= self.difficulty <= 1.0:
            raise ConfigError("difficulty", difficulty, "a number in [0, 1]")
        self._last_spawn: np.ndarray | None = None

    @property
    def ttc(self) -> float:
        """Nominal time to collision at the current difficulty (s)."""
        lo, hi = self.config.ttc
        return lo + (hi - lo) * self.difficulty

    @property
    def clearance(self) -> float:
        """Nominal intended surface clearance at the current difficulty (m)."""
        lo, hi = self.config.clearance
        return lo + (hi - lo) * self.difficulty

    def reset(self, world: World, rng: np.random.Generator) -> None:
        check_capacity(world.config, self.config.active_count, "active")
        self._last_spawn = np.full(world.batch_size, -np.inf)
        self.update(world, rng)

    def update(self, world: World, rng: np.random.Generator) -> None:
        cfg, s = self.config, world.state
        if self._last_spawn is None or self._last_spawn.shape[0] != world.batch_size:
            self._last_spawn = np.full(world.batch_size, -np.inf)
        rel = s.intr_pos - s.ego_pos[:, None, :]
        dist = norm(rel)
        receding = np.einsum("bmk,bmk->bm", rel, s.intr_vel - s.ego_vel[:, None, :]) > 0
        stale = s.active & ~s.pinned & ((s.intr_age > cfg.max_age) | ((dist > cfg.despawn_distance) & receding))
        if stale.any():
            world.despawn(stale)

        count = (s.active & ~s.pinned).sum(axis=1)
        need = np.maximum(cfg.active_count - count, 0)
        due = (need > 0) & (s.time - self._last_spawn >= cfg.spawn_interval - 1e-9) & ~s.reached
        envs = np.nonzero(due)[0]
        if len(envs) == 0:
            return
        # one encounter per due environment: its mode and size
        mode_e = rng.choice(4, size=len(envs), p=cfg.mode_probs)
        size_e = np.where(mode_e == MULTI_CONFLICT, rng.integers(cfg.multi_size[0], cfg.multi_size[1] + 1, len(envs)), 1)
        want = np.zeros(world.batch_size, dtype=np.int64)
        want[envs] = np.minimum(size_e, need[envs])
        b, m, member = fill_slots(world, want)
        if len(b) == 0:
            return
        self._last_spawn[envs] = s.time[envs]
        mode = np.zeros(world.batch_size, dtype=np.int64)
        mode[envs] = mode_e
        self._spawn_encounters(world, rng, b, m, member, mode[b])

    def _spawn_encounters(self, world: World, rng: np.random.Generator, b: np.ndarray, m: np.ndarray,
                          member: np.ndarray, mode: np.ndarray) -> None:
        cfg, s, wc = self.config, world.state, world.config
        n = len(b)
        jit = cfg.jitter
        T = self.ttc * rng.uniform(1 - jit, 1 + jit, n)
        clear = self.clearance * rng.uniform(1 - jit, 1 + jit, n)
        kind = rng.choice(3, size=n, p=cfg.type_probs).astype(np.int8)
        radius = np.asarray(wc.intruder_radius)[kind]
        # per-member mode: multi-conflict = one collision-course intruder plus near-misses
        eff = np.where(mode == MULTI_CONFLICT, np.where(member == 0, COLLISION_COURSE, NEAR_MISS), mode)
        miss = np.where(eff == COLLISION_COURSE, 0.0, clear + wc.ego_radius + radius)

        ego_p, ego_v = s.ego_pos[b], s.ego_vel[b]
        ego_speed = norm(ego_v)
        goal_dir = unit(s.goal[b] - ego_p)
        h = np.where((ego_speed > 0.5)[:, None], unit(ego_v), goal_dir)
        f, left, up = heading_basis(h)
        pitch = np.deg2rad(cfg.pitch_deg)
        frontal = np.deg2rad(cfg.frontal_yaw_deg)
        yaw = rng.uniform(-frontal, frontal, n)
        # crossing: from either side; multi-conflict: members fanned out around the frontal yaw
        side = rng.choice([-1.0, 1.0], n)
        yaw = np.where(eff == CROSSING, side * rng.uniform(np.deg2rad(70), np.deg2rad(110), n), yaw)
        yaw = np.where(mode == MULTI_CONFLICT, yaw + member * side * rng.uniform(np.deg2rad(40), np.deg2rad(70), n), yaw)
        # the approach direction: the intruder moves along -incoming from in front (yaw about +f)
        pitch_draw = rng.uniform(-pitch, pitch, n)
        speed = rng.uniform(*cfg.speed, n)
        lo, hi = world.altitude_band(kind)
        outside = lambda z: (z < lo) | (z > hi)  # noqa: E731
        # an ego predicted below the floor (or above a ceiling) is met at the band's edge instead
        meet = ego_p + ego_v * T[:, None]
        meet[:, 2] = np.clip(meet[:, 2], lo, hi)
        raw = np.where((eff == CROSSING)[:, None], h * rng.choice([-1.0, 1.0], n)[:, None], rng.normal(size=(n, 3)))

        def approach(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """Velocity and spawn point at pitch ``p``: the closest approach at T, ``miss`` off the
            meeting point perpendicular to the relative velocity, on the side that stays in the band."""
            v = -rotate(f, left, up, yaw, p) * speed[:, None]
            w_hat = unit(v - ego_v)
            offset = unit(raw - dot(raw, w_hat)[:, None] * w_hat, up) * miss[:, None]
            offset = np.where(outside(meet[:, 2] + offset[:, 2])[:, None], -offset, offset)
            return v, meet + offset - v * T[:, None]

        # the straight path from the spawn point to the closest approach stays above the floor
        # (below a ceiling): else the approach comes from the mirrored pitch, else level, offset level
        v_i, pos = approach(pitch_draw)
        bad = outside(pos[:, 2]) | outside(pos[:, 2] + v_i[:, 2] * T)
        if bad.any():
            v2, p2 = approach(-pitch_draw)
            v_i, pos = np.where(bad[:, None], v2, v_i), np.where(bad[:, None], p2, pos)
            bad = outside(pos[:, 2]) | outside(pos[:, 2] + v_i[:, 2] * T)
        if bad.any():
            fl, ll, ul = heading_basis(h[bad] * np.array([1.0, 1.0, 0.0]))
            vl = -rotate(fl, ll, ul, yaw[bad], np.zeros(int(bad.sum()))) * speed[bad, None]
            side_l = unit(cross(vl - ego_v[bad], UP), ll) * np.sign(dot(raw[bad], ll) + 1e-12)[:, None]
            v_i[bad] = vl
            pos[bad] = meet[bad] + side_l * miss[bad, None] - vl * T[bad, None]

        # static obstacles: on the ego's path ahead, offset sideways; the ego closes the gap
        static = kind == STATIC
        if static.any():
            v_ahead = np.maximum(ego_speed, cfg.nominal_speed)
            side_s = cross(h, UP) * rng.choice([-1.0, 1.0], n)[:, None]
            jitter = rng.uniform(-0.3, 0.3, n)
            ahead = ego_p + h * (v_ahead * T)[:, None]

            def static_spot(j: np.ndarray) -> np.ndarray:
                s_off = unit(side_s + up * j[:, None], left)
                s_off = unit(s_off - dot(s_off, h)[:, None] * h, left)
                return ahead + s_off * miss[:, None]

            s_pos = static_spot(jitter)  # into the ground? the mirrored vertical jitter is as far off the path
            s_pos = np.where(outside(s_pos[:, 2])[:, None], static_spot(-jitter), s_pos)
            pos = np.where(static[:, None], s_pos, pos)
            v_i = np.where(static[:, None], 0.0, v_i)
        # never spawn on top of the ego
        gap = pos - ego_p
        dist = norm(gap)
        too_close = dist < cfg.min_spawn_distance
        if too_close.any():
            pos[too_close] = ego_p[too_close] + unit(gap[too_close], h[too_close]) * cfg.min_spawn_distance
        pos[:, 2] = np.clip(pos[:, 2], lo, hi)  # what no geometry above could place in the band
        amp, freq, phase = bird_params(rng, kind, cfg.bird_amplitude, cfg.bird_frequency)
        # a bird's oscillation is phased so that its displacement is back to zero at time T
        phase = np.where(kind == BIRD, np.pi / 2 - np.pi * freq * T, phase)
        world.spawn(b, m, pos, v_i, kind, amp, freq, phase, mode=eff.astype(np.int8), ttc=T,
                    clearance=miss - wc.ego_radius - radius)


def make(name: str, difficulty: float | None = None, config: CurriculumConfig | None = None) -> CurriculumSpawner:
    """The curriculum under profile ``name``, from ``config`` (default: the default curriculum)."""
    return CurriculumSpawner(replace(config or CurriculumConfig(), profile=name), difficulty)


FAMILY = Family(tuple(PROFILES), make)
