"""The search: a fixed pattern of candidate commands, each scored on the forecast, the cheapest flown.

The candidates (:func:`search_candidates`) are the nominal velocity, hold and brake, then rings of
directions in the goal's heading frame (:func:`direction_pattern`) at each of the speeds. The
oracle's :func:`search` scores them on a :class:`~era.forecast.scene.Scene` (:mod:`era.forecast.predict`),
the planner's :func:`search_events` on the event list's compiled forecast (:mod:`era.forecast.kernels`):
the same numbers. ERA's verification scores the same candidates in its wide search. Ties go to the
earliest, nominal first.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numba
import numpy as np

from era.forecast.config import SearchConfig
from era.forecast.kernels import forecast_events
from era.forecast.predict import predict, score
from era.forecast.scene import Scene
from era.world.actions import nominal_velocity, speed_clip
from era.world.config import EventConfig, WorldConfig
from era.world.events import Observation

#: Candidate kinds of the search, in the order they come first in its candidate set.
NOMINAL, HOLD, BRAKE = 0, 1, 2
SEARCH_KINDS = ("nominal", "hold", "brake")


def direction_pattern(config: SearchConfig) -> np.ndarray:
    """Unit directions [Nd,3] in a heading frame (forward, left, up): one ring per elevation."""
    rings = []
    for elevation, n in zip(config.elevations_deg, config.ring_sizes):
        e = np.deg2rad(elevation)
        az = 2.0 * np.pi * np.arange(n) / n
        rings.append(np.stack([np.cos(e) * np.cos(az), np.cos(e) * np.sin(az), np.full(n, np.sin(e))], axis=1))
    return np.concatenate(rings)


def search_candidates(goal_delta: np.ndarray, ego_vel: np.ndarray, config: SearchConfig, pattern: np.ndarray,
                      v_max: float) -> np.ndarray:
    """The search's commands [B,C,3] (m/s) for egos with ``goal_delta`` and ``ego_vel`` [B,3]: nominal,
    hold, brake, then ``pattern`` [Nd,3] (a heading frame's unit directions, :func:`direction_pattern`)
    at each of ``config.speeds``, clipped to ``v_max``."""
    g = np.asarray(goal_delta, dtype=np.float64)
    yaw = np.arctan2(g[:, 1], g[:, 0])
    return _candidate_rows(np.cos(yaw), np.sin(yaw), nominal_velocity(g, config.nominal),
                           np.ascontiguousarray(ego_vel, dtype=np.float64), np.ascontiguousarray(pattern, dtype=np.float64),
                           _speeds(config.speeds), float(v_max))


@lru_cache(maxsize=16)
def _speeds(speeds: tuple[float, ...]) -> np.ndarray:
    """A config's speeds as a read-only float64 array, made once."""
    a = np.asarray(speeds, dtype=np.float64)
    a.flags.writeable = False
    return a


@numba.njit(cache=True, nogil=True)
def _candidate_rows(cos_yaw, sin_yaw, nominal, ego_vel, pattern, speeds, v_max):  # pragma: no cover - compiled
    """:func:`search_candidates`' commands, row by row: each direction turned into the goal's heading frame
    as ``einsum("dj,bjk->bdk", pattern, frame)`` sums it (two non-zero products and a zero one, so the
    order changes no bit), scaled by each speed, then every command clipped as ``speed_clip`` clips
    (its norm ``(x² + z²) + y²``, as ``einsum`` adds a 3-vector's squares)."""
    B, Nd, S = len(cos_yaw), len(pattern), len(speeds)
    C = 3 + S * Nd
    out = np.empty((B, C, 3))
    for b in range(B):
        c, s = cos_yaw[b], sin_yaw[b]
        for j in range(3):
            out[b, 0, j] = nominal[b, j]
            out[b, 1, j] = ego_vel[b, j]
            out[b, 2, j] = 0.0
        for d in range(Nd):
            p0, p1, p2 = pattern[d, 0], pattern[d, 1], pattern[d, 2]
            x = (p0 * c + p1 * -s) + p2 * 0.0
            y = (p0 * s + p1 * c) + p2 * 0.0
            z = (p0 * 0.0 + p1 * 0.0) + p2 * 1.0
            for i in range(S):
                col = 3 + i * Nd + d
                out[b, col, 0], out[b, col, 1], out[b, col, 2] = speeds[i] * x, speeds[i] * y, speeds[i] * z
        for col in range(C):
            x, y, z = out[b, col, 0], out[b, col, 1], out[b, col, 2]
            scale = min(1.0, v_max / max(np.sqrt((x * x + z * z) + y * y), 1e-12))
            out[b, col, 0], out[b, col, 1], out[b, col, 2] = x * scale, y * scale, z * scale
    return out


#: The seeded search's coarse ring: directions in the goal's heading frame (8 level, 4 at ±35°, up and
#: down) at two speeds (m/s), beside the perturbations of its seeds.
COARSE_ELEVATIONS, COARSE_RING_SIZES, COARSE_SPEEDS = (0.0, 35.0, -35.0, 90.0, -90.0), (8, 4, 4, 1, 1), (2.0, 4.5)
#: Each seed's perturbations: turned by these yaws and pitches (deg), and scaled by these speed factors.
SEED_YAWS_DEG, SEED_PITCHES_DEG, SEED_SCALES = (-40.0, -20.0, 20.0, 40.0), (-20.0, 20.0), (0.5, 1.5)


def seeded_candidates(goal_delta: np.ndarray, ego_vel: np.ndarray, seeds: np.ndarray, config: SearchConfig,
                      v_max: float) -> np.ndarray:
    """A cheaper search's commands [n,C,3]: nominal, hold and brake, a coarse ring (:data:`COARSE_SPEEDS`
    along :data:`COARSE_ELEVATIONS`' rings), and each of ``seeds`` [n,S,3] (e.g. the best retrieved
    commands) with its perturbations (turned, pitched, scaled), clipped to ``v_max``."""
    coarse = replace(config, elevations_deg=COARSE_ELEVATIONS, ring_sizes=COARSE_RING_SIZES, speeds=COARSE_SPEEDS)
    base = search_candidates(goal_delta, ego_vel, coarse, direction_pattern(coarse), v_max)
    n, S = seeds.shape[:2]
    speed = np.sqrt(np.einsum("nsk,nsk->ns", seeds, seeds))
    yaw = np.arctan2(seeds[..., 1], seeds[..., 0])
    pitch = np.arcsin(np.clip(seeds[..., 2] / np.maximum(speed, 1e-12), -1.0, 1.0))
    turns = [(np.deg2rad(dy), 0.0, 1.0) for dy in SEED_YAWS_DEG] + [(0.0, np.deg2rad(dp), 1.0) for dp in SEED_PITCHES_DEG]
    turns += [(0.0, 0.0, f) for f in SEED_SCALES]
    out = [seeds]
    for dy, dp, f in turns:
        y, p, v = yaw + dy, np.clip(pitch + dp, -np.pi / 2, np.pi / 2), speed * f
        out.append(np.stack([v * np.cos(p) * np.cos(y), v * np.cos(p) * np.sin(y), v * np.sin(p)], axis=-1))
    perturbed = np.stack(out, axis=2).reshape(n, S * len(out), 3)
    return np.concatenate([base, speed_clip(perturbed, v_max)], axis=1)


def search(scene: Scene, config: SearchConfig, pattern: np.ndarray, v_max: float,
           prev: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """The oracle's search: score every search candidate on ``scene``, fly the cheapest (ties: the
    earliest, nominal first). Returns the commands [B,3] and what the search saw (``index``,
    ``n_candidates``, ``considered``, ``free`` candidates, ``min_clearance`` and ``cost`` of the chosen)."""
    cmds = search_candidates(scene.goal_delta, scene.ego_vel, config, pattern, min(float(v_max), scene.v_max))
    pred = predict(scene, cmds, config, v_max)
    _, cost = score(scene, pred, cmds, cmds[:, NOMINAL], config, prev)
    return _cheapest(cmds, cost, pred.min_clearance, pred.considered)


def search_events(obs: Observation, rows: np.ndarray, config: SearchConfig, pattern: np.ndarray, v_max: float,
                  world: WorldConfig | None = None, events: EventConfig | None = None,
                  prev: np.ndarray | None = None, motion: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """The planner: :func:`search` on the event list's forecast of the observation rows ``rows``
    (:func:`~era.forecast.kernels.forecast_events`, the same numbers as :func:`search` on
    :func:`~era.forecast.scene.scene_from_events`; ``motion``: each row's motion model, as
    :func:`~era.forecast.kernels.forecast_events` takes it)."""
    v_lim = min(float(v_max), float((world or WorldConfig()).v_max))
    cmds = search_candidates(obs.goal_delta[rows], obs.ego_velocity[rows], config, pattern, v_lim)
    f = forecast_events(obs, rows, cmds, cmds[:, NOMINAL], config, v_max, world, events, prev, motion)
    return _cheapest(cmds, f.cost, f.min_clearance, f.considered)


def _cheapest(cmds: np.ndarray, cost: np.ndarray, min_clearance: np.ndarray, considered: np.ndarray
              ) -> tuple[np.ndarray, dict]:
    """The search's choice: each row's cheapest command (the first of equal costs) and what it saw."""
    best = np.argmin(cost, axis=1)
    rows = np.arange(len(best))
    info = {"index": best, "n_candidates": cmds.shape[1], "considered": considered,
            "free": (min_clearance >= 0.0).sum(axis=1), "min_clearance": min_clearance[rows, best],
            "cost": cost[rows, best]}
    return cmds[rows, best], info
