"""Spawners keep a world's intruders alive: the expert one and the adversarial curriculum.

Both work on whole batches: the slots to refill are found with array masks and every
new intruder of a step is drawn in one vectorised call. Both keep to the world's altitude band
(:meth:`World.altitude_band`: drones and birds ``intruder_floor`` above the ground, statics
standing on it, as far below a ceiling), by geometry where they can (a mirrored elevation, the
opposite miss side), so that an encounter still realises its intended time and clearance.
"""

from __future__ import annotations

import numpy as np

from ..config import (
    BIRD,
    DRONE,
    ENCOUNTER_MODES,
    STATIC,
    CurriculumConfig,
    ExpertSpawnerConfig,
    WorldConfig,
)
from ..errors import ConfigError
from ..geometry import cross, dot, norm, unit
from .sim import World

COLLISION_COURSE, NEAR_MISS, CROSSING, MULTI_CONFLICT = range(4)
_UP = np.array([0.0, 0.0, 1.0])


def heading_basis(h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal frames (forward, left, up) [n,3] each, from forward directions ``h`` [n,3]."""
    f = unit(h)
    left = unit(cross(_UP, f), np.array([0.0, 1.0, 0.0]))
    up = cross(f, left)
    return f, left, up


def rotate(f: np.ndarray, left: np.ndarray, up: np.ndarray, yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """Directions at ``yaw`` (about up) and ``pitch`` (rad) from the forward axis of each frame."""
    cp = np.cos(pitch)[:, None]
    return cp * np.cos(yaw)[:, None] * f + cp * np.sin(yaw)[:, None] * left + np.sin(pitch)[:, None] * up


def fill_slots(world: World, need: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pick up to ``need[b]`` free, unpinned slots in each environment.

    Returns:
        (b, m, rank): environment index, slot index and 0-based rank of the slot within its
        environment's picks, arrays of equal length.
    """
    s = world.state
    free = ~s.active & ~s.pinned
    rank = np.cumsum(free, axis=1) - 1
    pick = free & (rank < need[:, None])
    b, m = np.nonzero(pick)
    return b, m, rank[b, m]


def _bird_params(rng: np.random.Generator, kind: np.ndarray, amp_range, freq_range):
    n = len(kind)
    is_bird = kind == BIRD
    amp = np.where(is_bird, rng.uniform(*amp_range, size=n), 0.0)
    freq = np.where(is_bird, rng.uniform(*freq_range, size=n), 0.0)
    phase = rng.uniform(0.0, 2.0 * np.pi, size=n)
    return amp, freq, phase


class ExpertSpawner:
    """Up to ``max_active`` intruders ahead of the ego, spawned 7–12 m away on intercept courses,
    respawned once passed (DESIGN §4.2)."""

    def __init__(self, config: ExpertSpawnerConfig | None = None):
        self.config = config or ExpertSpawnerConfig()

    def reset(self, world: World, rng: np.random.Generator) -> None:
        _check_capacity(world.config, self.config.max_active, "max_active")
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
        amp, freq, phase = _bird_params(rng, kind, cfg.bird_amplitude, cfg.bird_frequency)
        world.spawn(b, m, pos, vel, kind, amp, freq, phase)


class CurriculumSpawner:
    """The adversarial curriculum (DESIGN §5): persistent density, four encounter modes.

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
        _check_capacity(world.config, self.config.active_count, "active")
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
            side_l = unit(cross(vl - ego_v[bad], _UP), ll) * np.sign(dot(raw[bad], ll) + 1e-12)[:, None]
            v_i[bad] = vl
            pos[bad] = meet[bad] + side_l * miss[bad, None] - vl * T[bad, None]

        # static obstacles: on the ego's path ahead, offset sideways; the ego closes the gap
        static = kind == STATIC
        if static.any():
            v_ahead = np.maximum(ego_speed, cfg.nominal_speed)
            side_s = cross(h, _UP) * rng.choice([-1.0, 1.0], n)[:, None]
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
        amp, freq, phase = _bird_params(rng, kind, cfg.bird_amplitude, cfg.bird_frequency)
        # a bird's oscillation is phased so that its displacement is back to zero at time T
        phase = np.where(kind == BIRD, np.pi / 2 - np.pi * freq * T, phase)
        world.spawn(b, m, pos, v_i, kind, amp, freq, phase, mode=eff.astype(np.int8), ttc=T,
                    clearance=miss - wc.ego_radius - radius)


def _check_capacity(world_cfg: WorldConfig, wanted: int, field_name: str) -> None:
    if wanted > world_cfg.max_intruders:
        raise ConfigError(field_name, wanted, f"at most max_intruders = {world_cfg.max_intruders} intruders")


def make_spawner(name: str, difficulty: float | None = None,
                 expert: ExpertSpawnerConfig | None = None,
                 curriculum: CurriculumConfig | None = None):
    """A spawner by name: ``expert``, ``none``, or a curriculum profile (``easy`` … ``extreme``)."""
    from ..config import PROFILES, replace
    from ..errors import UnknownNameError

    if name == "expert":
        return ExpertSpawner(expert)
    if name == "none":
        return None
    if name in PROFILES:
        base = curriculum or CurriculumConfig()
        return CurriculumSpawner(replace(base, profile=name), difficulty)
    raise UnknownNameError("spawner", name, ["expert", "none", *PROFILES])


__all__ = [
    "COLLISION_COURSE", "CROSSING", "ENCOUNTER_MODES", "MULTI_CONFLICT", "NEAR_MISS", "CurriculumSpawner",
    "DRONE", "ExpertSpawner", "fill_slots", "heading_basis", "make_spawner", "rotate", "unit",
]
