"""The compiled forecast of an event list: :func:`~era.forecast.predict.predict` and
:func:`~era.forecast.predict.score` on :func:`~era.forecast.scene.scene_from_events`, bit for bit.

An event list's bodies all move at constant velocity, so the deployable callers (the planner, ERA's
verification) take this path: one compiled pass over rows × candidates × steps × bodies that
allocates no array per step, about ten times faster at a single decision. The NumPy path stays the
definition; a test holds the two equal (where this CPU's NumPy sums in the same order: ``einsum``'s
order follows its SIMD dispatch).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

from era.config import cached_by_identity
from era.errors import InputError
from era.forecast.config import SearchConfig
from era.forecast.motion import PARAMS, pursuit_path, turn_path
from era.forecast.predict import checked_steps, step_weights
from era.forecast.scene import world_terms
from era.world.config import EventConfig, WorldConfig
from era.world.events import Observation


@dataclass(frozen=True)
class EventForecast:
    """What :func:`forecast_events` says of candidates [n,C,3] held over the horizon: the same numbers,
    bit for bit, as :func:`~era.forecast.predict.predict` and :func:`~era.forecast.predict.score` on
    :func:`~era.forecast.scene.scene_from_events` (the tests compare)."""

    safety: np.ndarray  # [n,C] collision + warning cost
    cost: np.ndarray  # [n,C] the planner's whole cost
    min_clearance: np.ndarray  # [n,C] smallest predicted clearance over the horizon (m)
    contact_time: np.ndarray  # [n,C] first predicted contact (s; inf: none)
    contact_body: np.ndarray  # [n,C] the event row met then (BODY_* for planes and none)
    considered: np.ndarray  # [n] bodies that can matter
    ego_z: np.ndarray  # [n] the ego's altitude the forecast assumed (m)


def forecast_events(obs: Observation, rows: np.ndarray, cmds: np.ndarray, nominal: np.ndarray,
                    config: SearchConfig, v_max: float | None = None, world: WorldConfig | None = None,
                    events: EventConfig | None = None, prev: np.ndarray | None = None,
                    motion: np.ndarray | None = None) -> EventForecast:
    """Score the commands ``cmds`` [n,C,3] of the observation rows ``rows`` [n] (a validated ``obs``)
    on the event list's forecast: one compiled pass, no array per step, body or candidate.

    Without ``motion``, the arithmetic is :func:`~era.forecast.predict.predict`'s and
    :func:`~era.forecast.predict.score`'s on :func:`~era.forecast.scene.scene_from_events`, operation
    for operation (float32 distances, the same reach bound over the rows scored together), so it is
    their fast path for the deployable controllers, not a second model. ``motion`` [B,K,PARAMS] (a
    world model's :class:`~era.forecast.world_model.Belief`): each event row moves by its own model
    (:func:`era.forecast.motion.body_positions`) and its clearance is reduced by its uncertainty
    radius, ``radius + growth·t``."""
    smooth = bool(config.smoothness_cost) and prev is not None and prev.shape == (len(rows), 3)
    rows, world_args = compiled_inputs(obs, rows, config, v_max, world, events, smooth, motion)
    out = forecast_rows(*observation_arrays(obs), rows,
                         np.ascontiguousarray(cmds, dtype=np.float64), np.ascontiguousarray(nominal, dtype=np.float64),
                         np.ascontiguousarray(prev, dtype=np.float64) if smooth else np.zeros((len(rows), 3)),
                         *world_args)
    return EventForecast(*out)


def observation_arrays(obs: Observation) -> tuple[np.ndarray, ...]:
    """``(events, mask, ego_velocity, goal_delta)`` as C-contiguous arrays (views stay views only when
    they already are): the one layout the kernels are compiled for, so that none compiles in flight."""
    return tuple(np.ascontiguousarray(a) for a in (obs.events, obs.mask, obs.ego_velocity, obs.goal_delta))


def compiled_inputs(obs: Observation, rows: np.ndarray, config: SearchConfig, v_max: float | None,
                    world: WorldConfig | None, events: EventConfig | None, smooth: bool = False,
                    motion: np.ndarray | None = None) -> tuple:
    """``(rows, args)``: the rows as the compiled pass reads them, and its arguments after the
    commands: the world's per-type terms, the step pattern, the cost's scalars, the reach bound
    (:func:`~era.forecast.predict.predict`'s: the fastest command or ego speed among ``rows``) and
    each event row's motion."""
    if motion is None:
        motion_args = (_NO_MOTION, False)
    elif motion.shape != (*obs.mask.shape, PARAMS):
        raise InputError(f"motion: expected shape {(*obs.mask.shape, PARAMS)} (the observation's rows), "
                         f"got {motion.shape}")
    else:
        motion_args = (np.ascontiguousarray(motion, dtype=np.float64), True)
    static = _static_inputs(config, world, events, smooth)
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    v_reach = max(static[-1] if v_max is None else float(v_max), static[-1],
                  _fastest(np.ascontiguousarray(obs.ego_velocity), rows))
    return rows, (*static[:8], v_reach, static[8], *motion_args)


@cached_by_identity
def _static_inputs(config: SearchConfig, world: WorldConfig | None, events: EventConfig | None, smooth: bool) -> tuple:
    """What :func:`compiled_inputs` passes that depends on the setting alone, made once per setting:
    ``(radius_of, lo, hi, ks, t, ramp_max, step weights, cost terms, has_ceiling, world v_max)``."""
    world, sensing, radius_of, lo, hi = world_terms(world, events)
    ks, t, ramp_max = checked_steps(config.horizon, config.check_every, float(world.dt), float(world.a_max))
    return (radius_of, lo, hi, ks, t, ramp_max, _step_weights(config, float(world.dt), float(world.a_max)),
            _cost_terms(config, world, sensing, smooth), world.ceiling is not None, float(world.v_max))


@numba.njit(cache=True, nogil=True)
def _fastest(ego_vel, rows):  # pragma: no cover - compiled
    """The largest ego speed among ``rows`` (0 for none), its squares summed ``(x² + y²) + z²`` as NumPy's
    ``(v * v).sum(axis=1)`` adds them."""
    m = 0.0
    for b in rows:
        x, y, z = ego_vel[b, 0], ego_vel[b, 1], ego_vel[b, 2]
        m = max(m, np.sqrt((x * x + y * y) + z * z))
    return m


#: The motion argument of a forecast without one (the kernel reads no row of it).
_NO_MOTION = np.zeros((1, 1, PARAMS))
_NO_MOTION.flags.writeable = False


@lru_cache(maxsize=16)
def _step_weights(config: SearchConfig, dt: float, a_max: float) -> np.ndarray:
    """:func:`~era.forecast.predict.step_weights` of a setting, made once (read-only)."""
    ks, t, _ = checked_steps(config.horizon, config.check_every, dt, a_max)
    w = np.ascontiguousarray(step_weights(config.discount, ks, t), dtype=np.float64)
    w.flags.writeable = False
    return w


@lru_cache(maxsize=32)
def _cost_terms(config: SearchConfig, world: WorldConfig, sensing: float, smooth: bool) -> np.ndarray:
    """The scalars of :func:`forecast_rows`, in its order, made once per setting."""
    out = np.array([sensing, world.dt, world.a_max, world.ego_radius, world.warning_distance,
                    (world.ego_radius + world.warning_distance) + config.margin, config.margin,
                    1.0 if world.ground else 0.0, 0.0 if world.ceiling is None else world.ceiling,
                    config.collision_cost, config.collision_depth_cost, config.warning_cost,
                    config.warning_depth_cost, config.progress_cost, config.nominal_cost,
                    config.smoothness_cost if smooth else 0.0], dtype=np.float64)
    out.flags.writeable = False
    return out


@numba.njit(cache=True, nogil=True)
def forecast_rows(events, mask, ego_vel, goal_delta, rows, cmds, nominal, prev, radius_of, lo_of, hi_of,
                  ks, t, ramp_max, w_step, terms, v_reach, has_ceiling, motion, has_motion):  # pragma: no cover
    """The compiled pass of :func:`forecast_events` (its rows each on their own, the reach bound ``v_reach``
    aside; its arguments after ``prev``: :func:`compiled_inputs`). Every sum is NumPy's order in
    :func:`~era.forecast.predict.predict` and :func:`~era.forecast.predict.score`: a 3-vector's squared
    norm ``(x² + z²) + y²`` as ``einsum`` adds it, the float32 distances ``(x² + y²) + z²``, steps and
    cumulative sums in turn. With ``has_motion``, each body moves by its row of ``motion`` as
    :func:`era.forecast.motion.body_positions` moves it, and its radius grows by its uncertainty."""
    sensing, dt, a_max, ego_r, wd = terms[0], terms[1], terms[2], terms[3], terms[4]
    thresh, margin, ground, ceiling = terms[5], terms[6], terms[7] > 0.0, terms[8]
    cc, cdc, wc, wdc, pc, nc, sc = terms[9], terms[10], terms[11], terms[12], terms[13], terms[14], terms[15]
    n, C = cmds.shape[0], cmds.shape[1]
    M = events.shape[1]
    K = ks.shape[0]
    N = ramp_max.shape[0]
    safety = np.zeros((n, C))
    cost = np.empty((n, C))
    min_clear = np.empty((n, C))
    c_time = np.empty((n, C))
    c_body = np.empty((n, C), np.int64)
    considered = np.zeros(n, np.int64)
    ego_zs = np.empty(n)
    q = np.empty((M, K, 3))
    qf = np.empty((M, K, 3), np.float32)
    reach_r = np.empty((M, K), np.float32)
    live = np.empty(M, np.int64)
    ego = np.empty((K, 3))
    path = np.empty((N + 1, 3))
    for r in range(n):
        b = rows[r]
        v0x, v0y, v0z = ego_vel[b, 0], ego_vel[b, 1], ego_vel[b, 2]
        # the ego's altitude: the ground event is the plane's point straight below it
        zsum = 0.0
        found = False
        for m in range(M):
            if mask[b, m] and events[b, m, 0] == 3.0:
                zsum += events[b, m, 3]
                found = True
            else:
                zsum += 0.0
        z0 = -zsum if found else sensing
        ego_zs[r] = z0
        # the bodies that can matter, each moving at its listed velocity, held in its altitude band
        n_live = 0
        for m in range(M):
            if not (mask[b, m] and events[b, m, 0] < 3.0):
                continue
            kind = int(events[b, m, 0])
            moving = kind != 2
            px, py, pz = events[b, m, 1], events[b, m, 2], events[b, m, 3]
            vx = events[b, m, 4] + v0x if moving else 0.0
            vy = events[b, m, 5] + v0y if moving else 0.0
            vz = events[b, m, 6] + v0z if moving else 0.0
            zlo, zhi = lo_of[kind] - z0, hi_of[kind] - z0
            rad = radius_of[kind]
            model, r0, grow = 0, 0.0, 0.0
            if has_motion and moving:
                model, r0, grow = int(motion[b, m, 0]), motion[b, m, 15], motion[b, m, 14]
            elif has_motion:
                r0 = motion[b, m, 15]
            if model == 3:  # a pursuit: stepped every physics step, toward the ego flying on at its velocity
                pursuit_path(px, py, pz, vx, vy, vz, v0x, v0y, v0z, motion[b, m, 11] * dt, dt, path)
            elif model == 2:  # a turn: stepped every physics step, moved before it turns
                turn_path(px, py, pz, motion[b, m], dt, path)
            gmin = np.inf
            for k in range(K):
                tk = t[k]
                if model == 1:  # a sway: base velocity plus the sinusoid's displacement since now
                    w, since = motion[b, m, 10], motion[b, m, 13]
                    dc = np.cos(w * since) - np.cos(w * (since + tk))
                    ds = np.sin(w * (since + tk)) - np.sin(w * since)
                    qx = px + tk * motion[b, m, 1] + dc * motion[b, m, 4] / w + ds * motion[b, m, 7] / w
                    qy = py + tk * motion[b, m, 2] + dc * motion[b, m, 5] / w + ds * motion[b, m, 8] / w
                    qz = pz + tk * motion[b, m, 3] + dc * motion[b, m, 6] / w + ds * motion[b, m, 9] / w
                elif model == 2 or model == 3:
                    qx, qy, qz = path[ks[k], 0], path[ks[k], 1], path[ks[k], 2]
                else:
                    qx, qy = px + tk * vx, py + tk * vy
                    qz = pz + tk * vz
                qz = min(max(qz, zlo), zhi)
                q[n_live, k, 0], q[n_live, k, 1], q[n_live, k, 2] = qx, qy, qz
                dx, dy, dz = qx - tk * v0x, qy - tk * v0y, qz - tk * v0z
                g1 = np.sqrt(qx * qx + qz * qz + qy * qy) - v_reach * tk
                g2 = np.sqrt(dx * dx + dz * dz + dy * dy) - 0.5 * a_max * tk * (tk + dt)
                rk = rad + (r0 + grow * tk) if has_motion else rad
                g = max(g1, g2) - rk
                if g < gmin:
                    gmin = g
            if gmin < thresh:
                for k in range(K):
                    for j in range(3):
                        qf[n_live, k, j] = np.float32(q[n_live, k, j])
                    rk = rad + (r0 + grow * t[k]) if has_motion else rad
                    reach_r[n_live, k] = np.float32(ego_r + rk)
                live[n_live] = m
                n_live += 1
        considered[r] = n_live
        gx, gy, gz = goal_delta[b, 0], goal_delta[b, 1], goal_delta[b, 2]
        for c in range(C):
            cx, cy, cz = cmds[r, c, 0], cmds[r, c, 1], cmds[r, c, 2]
            ddx, ddy, ddz = cx - v0x, cy - v0y, cz - v0z
            dn = np.sqrt(ddx * ddx + ddz * ddz + ddy * ddy)
            den = max(dn, 1e-12)
            ux, uy, uz = ddx / den, ddy / den, ddz / den
            # the ego tracks the command under the acceleration limit (closed form, every step summed)
            s = 0.0
            k = 0
            for j in range(N):
                s += min(ramp_max[j], dn)
                if k < K and ks[k] == j + 1:
                    fk = float(ks[k])
                    ego[k, 0] = dt * (fk * v0x + s * ux)
                    ego[k, 1] = dt * (fk * v0y + s * uy)
                    ego[k, 2] = dt * (fk * v0z + s * uz)
                    k += 1
            mc = np.inf
            first_t = np.inf
            first_b = -3
            acc = 0.0
            for k in range(K):
                ex, ey, ez = np.float32(ego[k, 0]), np.float32(ego[k, 1]), np.float32(ego[k, 2])
                best = np.float32(np.inf)
                body = -3
                for i in range(n_live):
                    ax = qf[i, k, 0] - ex
                    ay = qf[i, k, 1] - ey
                    az = qf[i, k, 2] - ez
                    dd = np.sqrt(ax * ax + ay * ay + az * az) - reach_r[i, k]
                    if dd < best:
                        best = dd
                        body = live[i]
                d = np.float64(best)
                if not np.isfinite(d):
                    body = -3
                z = z0 + ego[k, 2]
                if ground:
                    dp = z - ego_r
                    if dp < d:
                        body = -1
                    d = min(d, dp)
                if has_ceiling:
                    dp = ceiling - z - ego_r
                    if dp < d:
                        body = -2
                    d = min(d, dp)
                d = d - margin
                if d < mc:
                    mc = d
                if d < 0.0 and not np.isfinite(first_t):
                    first_t = t[k]
                    first_b = body
                per = (cc * (1.0 if d < 0.0 else 0.0) + cdc * max(-d, 0.0)
                       + wc * (1.0 if d < wd else 0.0) + wdc * max(wd - d, 0.0))
                acc += w_step[k] * per
            safety[r, c] = acc
            min_clear[r, c] = mc
            c_time[r, c] = first_t
            c_body[r, c] = first_b
            lx, ly, lz = ego[K - 1, 0] - gx, ego[K - 1, 1] - gy, ego[K - 1, 2] - gz
            ox, oy, oz = cx - nominal[r, 0], cy - nominal[r, 1], cz - nominal[r, 2]
            total = acc + pc * np.sqrt(lx * lx + lz * lz + ly * ly) + nc * np.sqrt(ox * ox + oz * oz + oy * oy)
            if sc != 0.0:
                jx, jy, jz = cx - prev[r, 0], cy - prev[r, 1], cz - prev[r, 2]
                total = total + sc * np.sqrt(jx * jx + jz * jz + jy * jy)
            cost[r, c] = total
    return safety, cost, min_clear, c_time, c_body, considered, ego_zs
