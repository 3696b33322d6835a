"""The forecast: where every body will be, and what each candidate command would meet over a horizon.

One implementation serves three callers:

- the privileged ``oracle``, on a :class:`Scene` made from the world's true state
  (:func:`scene_from_truth`: every intruder's base velocity and oscillation, exactly);
- the deployable ``planner`` and ERA's verified retrieval, on a :class:`Scene` made from the event
  list alone (:func:`scene_from_events`): each listed body keeps its listed velocity
  (``Δv + v_ego``; statics at rest), the ground and ceiling events give the planes, radii come from
  the type code, and the ego's altitude from the ground event (without one the ego is at least the
  sensing radius up, and the forecast puts it there: the nearest the ground can be).

:func:`predict` holds each candidate command over the horizon; the ego tracks it exactly as the
world steps it (``v ← v + clip(v_cmd − v, a_max·dt)``, ``p ← p + v·dt``, in closed form) and every
physics step is checked. :func:`score` turns the predicted clearances into the planner's cost
(:class:`~era.forecast.config.SearchConfig`'s weights), and :func:`search` is the oracle's
sampling search over a fixed pattern of commands. Everything is batched over environments ×
candidates × predicted steps × bodies; no loop over any of them.

An event list's bodies all move at constant velocity, so the deployable callers take a compiled
path: :func:`forecast_events` (and :func:`search_events`, the planner) computes the same numbers
as :func:`predict` and :func:`score` on :func:`scene_from_events`, bit for bit, in one pass over
rows × candidates × steps × bodies that allocates no array per step, about ten times faster at a
single decision. The NumPy path stays the definition (and the oracle's, whose truth oscillates,
manoeuvres and pursues); a test holds the two equal (where this CPU's NumPy sums in the same
order: ``einsum``'s order follows its SIMD dispatch).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

from era.codes import GROUND, STATIC
from era.forecast.config import SearchConfig
from era.world.actions import nominal_velocity, speed_clip
from era.world.config import EventConfig, WorldConfig
from era.world.events import REL_POS, REL_VEL, TYPE, Observation
from era.world.sim import altitude_bands
from era.world.state import Manoeuvres, Pursuit, keep_in_band, pursue, steer

#: Candidate kinds of the search, in the order they come first in its candidate set.
NOMINAL, HOLD, BRAKE = 0, 1, 2
SEARCH_KINDS = ("nominal", "hold", "brake")

#: ``Prediction.body`` codes for the planes (bodies are indexed 0, 1, ... by their slot or event row).
BODY_GROUND, BODY_CEILING, BODY_NONE = -1, -2, -3


@dataclass(frozen=True)
class Scene:
    """B environments as a forecast sees them, in the ego's frame (positions relative to the ego).

    A body moves as ``q(t) = rel_pos + vel·t + amp·(sin(φ + ω t) − sin φ)·lat`` (``amp = 0``: constant
    velocity), its altitude held inside ``[z_min, z_max]`` as the world holds intruders.
    """

    rel_pos: np.ndarray  # [B,M,3] body centre minus ego position (m)
    vel: np.ndarray  # [B,M,3] base velocity (m/s)
    radius: np.ndarray  # [B,M] (m)
    active: np.ndarray  # [B,M] bool
    kind: np.ndarray  # [B,M] int type code (drone, bird, static)
    z_min: np.ndarray  # [B,M] lowest centre altitude the body is held at (m; -inf: none)
    z_max: np.ndarray  # [B,M] highest (m; inf: none)
    ego_z: np.ndarray  # [B] ego altitude (m)
    ego_vel: np.ndarray  # [B,3] (m/s)
    goal_delta: np.ndarray  # [B,3] goal minus ego position (m)
    ego_radius: float
    v_max: float
    a_max: float
    dt: float
    warning_distance: float
    ground: bool
    ceiling: float | None
    amp: np.ndarray | None = None  # [B,M] oscillation amplitude (m); None: no body oscillates
    omega: np.ndarray | None = None  # [B,M] (rad/s)
    osc_sin: np.ndarray | None = None  # [B,M] sin of the current phase
    osc_cos: np.ndarray | None = None  # [B,M]
    lat: np.ndarray | None = None  # [B,M,3] unit direction of the oscillation
    manoeuvre: Manoeuvres | None = None  # bodies that turn and change speed, stepped as the world steps them
    pursuit: Pursuit | None = None  # bodies that chase the ego, stepped along each candidate's path

    @property
    def batch_size(self) -> int:
        return self.rel_pos.shape[0]


def scene_from_truth(truth, sensing_radius: float | None = None) -> Scene:
    """The world's true state (an :class:`era.world.state.Truth`); ``sensing_radius``: keep only the
    intruders whose centre is closer than this (m; None: all)."""
    rel = truth.intr_pos - truth.ego_pos[:, None, :]
    active = truth.active.copy()
    if sensing_radius is not None:
        active &= np.einsum("bmk,bmk->bm", rel, rel) < sensing_radius ** 2
    osc = truth.oscillating
    return Scene(rel, truth.intr_base_vel, truth.intr_radius, active, truth.intr_type, truth.intr_z_min,
                 truth.intr_z_max, truth.ego_pos[:, 2].copy(), truth.ego_vel, truth.goal - truth.ego_pos,
                 float(truth.ego_radius), float(truth.v_max), float(truth.a_max), float(truth.dt),
                 float(truth.warning_distance), bool(truth.ground), truth.ceiling,
                 truth.intr_amp if osc else None, truth.intr_omega if osc else None,
                 truth.osc_sin if osc else None, truth.osc_cos if osc else None, truth.intr_lat if osc else None,
                 truth.manoeuvre, truth.pursuit)


def scene_from_events(obs: Observation, world: WorldConfig | None = None, events: EventConfig | None = None) -> Scene:
    """What an event list alone says (a validated :class:`Observation`): every intruder row a body at
    its listed position with velocity ``Δv + v_ego`` (statics at rest), its radius by type from
    ``world``; the ego at the ground event's altitude (at ``events.sensing_radius`` without one)."""
    world, sensing, radius_of, lo, hi = world_terms(world, events)
    ev, mask = obs.events, obs.mask
    code = ev[..., TYPE]
    active = mask & (code < GROUND)
    kind = np.where(active, code, STATIC).astype(np.intp)
    vel = np.where((active & (kind != STATIC))[..., None], ev[..., REL_VEL] + obs.ego_velocity[:, None, :], 0.0)
    ground_row = mask & (code == GROUND)
    # the ground event is the plane's point straight below the ego: Δp = (0, 0, −z)
    ego_z = np.where(ground_row.any(axis=1), -np.where(ground_row, ev[..., REL_POS][..., 2], 0.0).sum(axis=1), sensing)
    return Scene(np.where(active[..., None], ev[..., REL_POS], 0.0), vel, radius_of[kind], active, kind, lo[kind],
                 hi[kind], ego_z, obs.ego_velocity, obs.goal_delta, float(world.ego_radius), float(world.v_max),
                 float(world.a_max), float(world.dt), float(world.warning_distance), bool(world.ground),
                 None if world.ceiling is None else float(world.ceiling))


@lru_cache(maxsize=32)
def world_terms(world: WorldConfig | None, events: EventConfig | None) -> tuple:
    """``(world, sensing radius, radius per type code, lowest and highest centre altitude per type
    code)`` for a forecast on the event list (the defaults for None), made once per setting."""
    world = world or WorldConfig()
    lo, hi = altitude_bands(world)
    terms = (np.asarray(world.intruder_radius, np.float64), lo, hi)
    for a in terms:
        a.flags.writeable = False
    return (world, float((events or EventConfig()).sensing_radius), *terms)


@dataclass(frozen=True)
class Prediction:
    """Candidates [B,C,3] held over the horizon (:func:`predict`)."""

    steps: np.ndarray  # [K] physics steps checked
    t: np.ndarray  # [K] (s)
    ego: np.ndarray  # [B,K,C,3] ego position relative to the current one (m)
    clearance: np.ndarray  # [B,K,C] min surface distance over the bodies that matter and the planes, less the margin (m)
    considered: np.ndarray  # [B] bodies that can matter
    body: np.ndarray | None = None  # [B,K,C] the nearest body (its slot / event row; BODY_* for planes and none)

    @property
    def min_clearance(self) -> np.ndarray:
        """[B,C] the smallest predicted clearance over the horizon (m)."""
        return self.clearance.min(axis=1)

    def contact(self) -> tuple[np.ndarray, np.ndarray]:
        """``(time, body)`` [B,C] of the first predicted contact (clearance below 0): its time (s; inf:
        none) and the body met (BODY_NONE: none)."""
        hit = self.clearance < 0.0
        first = np.argmax(hit, axis=1)  # [B,C]
        any_hit = hit.any(axis=1)
        time = np.where(any_hit, self.t[first], np.inf)
        if self.body is None:
            return time, np.full(time.shape, BODY_NONE)
        body = self.body[np.arange(len(first))[:, None], first, np.arange(first.shape[1])]
        return time, np.where(any_hit, body, BODY_NONE)


def predict(scene: Scene, cmds: np.ndarray, config: SearchConfig, v_max: float | None = None,
            bodies: bool = False) -> Prediction:
    """Predict every command [B,C,3] held over ``config.horizon`` against every body's motion.

    Bodies that cannot come within the warning distance of any reachable ego position are left out
    first; every physics step is checked, the distances in float32 relative to the ego. ``v_max``:
    the fastest command the caller may fly (m/s; the reach bound uses the larger of it and the
    scene's); ``bodies``: also say which body is nearest at each step.
    """
    dt, a_max = scene.dt, scene.a_max
    v0 = scene.ego_vel
    ks, t, ramp_max = _steps(config.horizon, config.check_every, dt, a_max)

    # ego: v_j = v0 + min(j·a·dt, |Δ|)·û, p_k = p0 + dt·(k·v0 + Σ_{j≤k} min(j·a·dt, |Δ|)·û)
    delta = cmds - v0[:, None, :]
    dn = np.sqrt(np.einsum("bck,bck->bc", delta, delta))
    u = delta / np.maximum(dn, 1e-12)[..., None]
    ramp = np.minimum(ramp_max, dn[..., None])  # [B,C,N]
    S_all = np.cumsum(ramp, axis=2)
    S = S_all[:, :, ks - 1]  # [B,C,K]
    ego = dt * (ks[None, :, None, None] * v0[:, None, None, :]
                + S.transpose(0, 2, 1)[..., None] * u[:, None, :, :])  # [B,K,C,3] relative to p0

    # bodies, relative to p0; only those that can matter
    live = scene.active.copy()
    q = scene.rel_pos[:, None] + t[None, :, None, None] * scene.vel[:, None]  # [B,K,M,3]
    if scene.amp is not None:
        wt = scene.omega[:, None, :] * t[None, :, None]  # [B,K,M]
        sin_t = scene.osc_sin[:, None] * np.cos(wt) + scene.osc_cos[:, None] * np.sin(wt)
        q = q + (scene.amp[:, None] * (sin_t - scene.osc_sin[:, None]))[..., None] * scene.lat[:, None]
    # bodies are held inside their altitude band (off the ground, below a ceiling)
    z0 = scene.ego_z[:, None]
    q[..., 2] = np.clip(q[..., 2], (scene.z_min - z0)[:, None], (scene.z_max - z0)[:, None])
    if scene.manoeuvre is not None and scene.manoeuvre.on.any():  # stepped, not in closed form
        q = np.where(scene.manoeuvre.on[:, None, :, None], manoeuvre_positions(scene, int(ks[-1]))[:, ks - 1], q)
    # a body matters if it can come within the warning distance of a reachable ego position:
    # ‖p_k − p0‖ ≤ v_max·t and ‖p_k − p0 − v0·t‖ ≤ a_max·t·(t + dt)/2 (the discrete tracking)
    v_reach = max(scene.v_max if v_max is None else float(v_max), scene.v_max,
                  float(np.sqrt((v0 * v0).sum(axis=1)).max(initial=0.0)))
    drift = q - t[None, :, None, None] * v0[:, None, None, :]
    gap = np.maximum(np.sqrt(np.einsum("bkmj,bkmj->bkm", q, q)) - v_reach * t[None, :, None],
                     np.sqrt(np.einsum("bkmj,bkmj->bkm", drift, drift))
                     - (0.5 * a_max * t * (t + dt))[None, :, None]) - scene.radius[:, None]
    live &= gap.min(axis=1) < scene.ego_radius + scene.warning_distance + config.margin
    chasing = scene.pursuit is not None and bool((scene.pursuit.on & scene.active).any())
    if chasing:  # a pursuer's path depends on each candidate's: scored on its own below
        live &= ~scene.pursuit.on
    n_live = live.sum(axis=1)
    Mp = int(n_live.max(initial=0))

    # min surface distance per candidate and predicted step over the bodies that matter (float32,
    # the positions being relative to p0; each distance from its own difference, so a row's numbers
    # never depend on the rows batched with it)
    body = None
    if Mp:
        order = np.argsort(~live, axis=1, kind="stable")[:, :Mp]  # [B,Mp] live slots first
        at = (np.arange(live.shape[0])[:, None], order)  # plain fancy indexing: the same values, less overhead
        qs = q.transpose(0, 2, 1, 3)[at].transpose(0, 2, 1, 3).astype(np.float32)  # [B,K,Mp,3]
        reach_r = np.where(live[at], scene.ego_radius + scene.radius[at], -np.inf).astype(np.float32)
        qT = qs.transpose(3, 0, 1, 2)[..., None]
        eT = ego.astype(np.float32).transpose(3, 0, 1, 2)[:, :, :, None, :]
        d2 = qT[0] - eT[0]
        d2 *= d2
        for j in (1, 2):
            dj = qT[j] - eT[j]
            dj *= dj
            d2 += dj
        np.sqrt(d2, out=d2)
        d2 -= reach_r[:, None, :, None]
        d = d2.min(axis=2).astype(np.float64)  # [B,K,C]
        if bodies:
            nearest = np.argmin(d2, axis=2)  # [B,K,C] into the live slots
            body = order[at[0][:, :, None], nearest]
            body = np.where(np.isfinite(d), body, BODY_NONE)
    else:
        d = np.full(ego.shape[:3], np.inf)
        if bodies:
            body = np.full(d.shape, BODY_NONE)
    if chasing:
        n = int(ks[-1])
        ego_all = dt * (np.arange(1, n + 1)[None, :, None, None] * v0[:, None, None, :]
                        + S_all.transpose(0, 2, 1)[..., None] * u[:, None, :, :])  # [B,N,C,3]
        dp, slot = pursuer_clearance(scene, ego_all, ks)
        n_live = n_live + (scene.pursuit.on & scene.active).sum(axis=1)
        if bodies:
            body = np.where(dp < d, slot, body)
        d = np.minimum(d, dp)
    z = scene.ego_z[:, None, None] + ego[..., 2]
    for on, plane, code in ((scene.ground, lambda: z - scene.ego_radius, BODY_GROUND),
                            (scene.ceiling is not None, lambda: scene.ceiling - z - scene.ego_radius, BODY_CEILING)):
        if on:
            dp = plane()
            if bodies:
                body = np.where(dp < d, code, body)
            d = np.minimum(d, dp)
    return Prediction(ks, t, ego, d - config.margin, n_live, body)


def manoeuvre_positions(scene: Scene, n_steps: int) -> np.ndarray:
    """[B,N,M,3] every body's position relative to the ego's current one after each of the next
    ``n_steps`` physics steps, stepped exactly as the world steps its intruders (move, keep in the
    altitude band, steer: :func:`era.world.state.steer`); meaningful for the manoeuvring bodies."""
    m = scene.manoeuvre.copy()
    pos = scene.rel_pos.copy()
    pos[..., 2] += scene.ego_z[:, None]  # the band is absolute
    vel = scene.vel.copy()
    out = np.empty((scene.batch_size, n_steps, *pos.shape[1:]))
    for j in range(n_steps):  # a loop over time steps only: each is one batched step of every body
        pos += vel * scene.dt
        keep_in_band(pos, (vel,), scene.active, scene.z_min, scene.z_max)
        steer(m, vel, scene.dt)
        out[:, j] = pos
    out[..., 2] -= scene.ego_z[:, None, None]
    return out


def pursuit_positions(scene: Scene, slots: np.ndarray, ego_all: np.ndarray) -> np.ndarray:
    """[B,N,C,P,3] where the bodies ``slots`` [B,P] (pursuers) are after each of the next N physics
    steps while the ego flies each candidate's path ``ego_all`` [B,N,C,3] (both relative to the ego's
    current position), stepped as the world steps them: move, keep in the altitude band, turn
    toward the ego (:func:`era.world.state.pursue`)."""
    B, N, C = ego_all.shape[:3]
    at = (np.arange(B)[:, None], slots)
    P = slots.shape[1]
    grow = lambda a: np.broadcast_to(a[:, None], (B, C, P, *a.shape[2:]))  # noqa: E731 - one per candidate (a view)
    pos, vel = grow(scene.rel_pos[at]).copy(), grow(scene.vel[at]).copy()  # the two it steps
    z0 = scene.ego_z[:, None, None]
    pos[..., 2] += z0  # the band is absolute
    turn, speed = grow(scene.pursuit.turn_rate[at] * scene.dt), grow(scene.pursuit.speed[at])
    lo, hi, active = grow(scene.z_min[at]), grow(scene.z_max[at]), grow(scene.active[at])
    out = np.empty((B, N, C, P, 3))
    for j in range(N):  # a loop over time steps only: each is one batched step of every pursuer and candidate
        pos += vel * scene.dt
        keep_in_band(pos, (vel,), active, lo, hi)
        target = ego_all[:, j, :, None, :] + np.array([0.0, 0.0, 1.0]) * z0[..., None]
        vel = pursue(turn, speed, vel, pos, np.broadcast_to(target, pos.shape))
        out[:, j] = pos
    out[..., 2] -= z0[:, None]
    return out


def pursuer_clearance(scene: Scene, ego_all: np.ndarray, ks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(clearance [B,K,C], slot [B,K,C])``: the smallest surface distance to a pursuer at each checked
    step of each candidate's path, and that pursuer's slot (BODY_NONE where no pursuer is active)."""
    chasing = scene.pursuit.on & scene.active
    P = int(chasing.sum(axis=1).max())
    slots = np.argsort(~chasing, axis=1, kind="stable")[:, :P]
    at = (np.arange(len(slots))[:, None], slots)
    q = pursuit_positions(scene, slots, ego_all)[:, ks - 1]  # [B,K,C,P,3]
    diff = ego_all[:, ks - 1, :, None, :] - q
    gap = np.sqrt(np.einsum("bkcpj,bkcpj->bkcp", diff, diff)) - scene.ego_radius - scene.radius[at][:, None, None, :]
    gap = np.where(chasing[at][:, None, None, :], gap, np.inf)
    nearest = np.argmin(gap, axis=3)
    d = np.take_along_axis(gap, nearest[..., None], axis=3)[..., 0]
    return d, np.where(np.isfinite(d), slots[at[0][:, :, None], nearest], BODY_NONE)


@lru_cache(maxsize=16)
def _steps(horizon: float, check_every: int, dt: float, a_max: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The physics steps a forecast checks ``ks`` [K] (every ``check_every``-th and the last), their
    times ``t`` [K] (s) and the speed change each step can reach, ``j·a_max·dt`` for j = 1..N (m/s).
    Made once per setting: the arrays are read-only."""
    n_steps = max(1, int(round(horizon / dt)))
    ks = np.arange(check_every, n_steps + 1, check_every)
    if ks[-1] != n_steps:
        ks = np.append(ks, n_steps)
    out = (ks, ks * dt, np.arange(1, n_steps + 1) * (a_max * dt))
    for a in out:
        a.flags.writeable = False
    return out


def safety_cost(pred: Prediction, config: SearchConfig, warning_distance: float) -> np.ndarray:
    """[B,C] the collision and warning terms of the cost, each predicted step weighted ``discount ** t``."""
    d, wd = pred.clearance, float(warning_distance)
    w = step_weights(config.discount, pred.steps, pred.t)[None, :, None]
    per_step = (config.collision_cost * (d < 0.0) + config.collision_depth_cost * np.maximum(-d, 0.0)
                + config.warning_cost * (d < wd) + config.warning_depth_cost * np.maximum(wd - d, 0.0))
    return (w * per_step).sum(axis=1)


def score(scene: Scene, pred: Prediction, cmds: np.ndarray, nominal: np.ndarray, config: SearchConfig,
          prev: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(safety, cost)`` [B,C]: the safety terms, and the planner's whole cost (safety, the goal
    distance left at the horizon's end, the distance to the ``nominal`` [B,3] velocity and, with
    ``prev`` [B,3] and a smoothness weight, to the previous command)."""
    safety = safety_cost(pred, config, scene.warning_distance)
    end = pred.ego[:, -1] - scene.goal_delta[:, None, :]
    goal_left = np.sqrt(np.einsum("bck,bck->bc", end, end))
    off = cmds - nominal[:, None, :]
    cost = safety + config.progress_cost * goal_left + config.nominal_cost * np.sqrt(np.einsum("bck,bck->bc", off, off))
    if config.smoothness_cost and prev is not None and prev.shape == (scene.batch_size, 3):
        jump = cmds - prev[:, None, :]
        cost = cost + config.smoothness_cost * np.sqrt(np.einsum("bck,bck->bc", jump, jump))
    return safety, cost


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
    B = goal_delta.shape[0]
    g = goal_delta
    yaw = np.arctan2(g[:, 1], g[:, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    zero = np.zeros(B)
    frame = np.stack([np.stack([c, s, zero], axis=1), np.stack([-s, c, zero], axis=1),
                      np.tile([0.0, 0.0, 1.0], (B, 1))], axis=1)  # [B,3,3]
    dirs = np.einsum("dj,bjk->bdk", pattern, frame)  # [B,Nd,3]
    speeds = np.asarray(config.speeds, dtype=np.float64)
    sampled = (speeds[None, :, None, None] * dirs[:, None]).reshape(B, -1, 3)
    fixed = np.stack([nominal_velocity(g, config.nominal), ego_vel, np.zeros((B, 3))], axis=1)
    return speed_clip(np.concatenate([fixed, sampled], axis=1), v_max)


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
                  prev: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """The planner: :func:`search` on the event list's forecast of the observation rows ``rows``
    (:func:`forecast_events`, the same numbers as :func:`search` on :func:`scene_from_events`)."""
    v_lim = min(float(v_max), float((world or WorldConfig()).v_max))
    cmds = search_candidates(obs.goal_delta[rows], obs.ego_velocity[rows], config, pattern, v_lim)
    f = forecast_events(obs, rows, cmds, cmds[:, NOMINAL], config, v_max, world, events, prev)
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


# ---- the compiled forecast of an event list -------------------------------------------------------


@dataclass(frozen=True)
class EventForecast:
    """What :func:`forecast_events` says of candidates [n,C,3] held over the horizon: the same numbers,
    bit for bit, as :func:`predict` and :func:`score` on :func:`scene_from_events` (the tests compare)."""

    safety: np.ndarray  # [n,C] collision + warning cost
    cost: np.ndarray  # [n,C] the planner's whole cost
    min_clearance: np.ndarray  # [n,C] smallest predicted clearance over the horizon (m)
    contact_time: np.ndarray  # [n,C] first predicted contact (s; inf: none)
    contact_body: np.ndarray  # [n,C] the event row met then (BODY_* for planes and none)
    considered: np.ndarray  # [n] bodies that can matter
    ego_z: np.ndarray  # [n] the ego's altitude the forecast assumed (m)


def forecast_events(obs: Observation, rows: np.ndarray, cmds: np.ndarray, nominal: np.ndarray,
                    config: SearchConfig, v_max: float | None = None, world: WorldConfig | None = None,
                    events: EventConfig | None = None, prev: np.ndarray | None = None) -> EventForecast:
    """Score the commands ``cmds`` [n,C,3] of the observation rows ``rows`` [n] (a validated ``obs``)
    on the event list's forecast: one compiled pass, no array per step, body or candidate.

    The arithmetic is :func:`predict`'s and :func:`score`'s, operation for operation (float32
    distances, the same reach bound over the rows scored together), so it is their fast path for
    the deployable controllers, not a second model."""
    smooth = bool(config.smoothness_cost) and prev is not None and prev.shape == (len(rows), 3)
    rows, world_args = compiled_inputs(obs, rows, config, v_max, world, events, smooth)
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
                    world: WorldConfig | None, events: EventConfig | None, smooth: bool = False) -> tuple:
    """``(rows, args)``: the rows as the compiled pass reads them, and its arguments after the
    commands: the world's per-type terms, the step pattern, the cost's scalars and the reach bound
    (:func:`predict`'s: the fastest command or ego speed among ``rows``)."""
    world, sensing, radius_of, lo, hi = world_terms(world, events)
    ks, t, ramp_max = _steps(config.horizon, config.check_every, float(world.dt), float(world.a_max))
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    v0 = obs.ego_velocity[rows]
    v_reach = max(float(world.v_max) if v_max is None else float(v_max), float(world.v_max),
                  float(np.sqrt((v0 * v0).sum(axis=1)).max(initial=0.0)))
    return rows, (radius_of, lo, hi, ks, t, ramp_max, _step_weights(config, float(world.dt), float(world.a_max)),
                  _cost_terms(config, world, sensing, smooth), v_reach, world.ceiling is not None)


def step_weights(discount: float, ks: np.ndarray, t: np.ndarray) -> np.ndarray:
    """[K] the safety cost's weight per checked step: ``discount ** t`` times the physics steps it stands for."""
    return discount ** t * np.diff(np.concatenate([[0], ks]))


@lru_cache(maxsize=16)
def _step_weights(config: SearchConfig, dt: float, a_max: float) -> np.ndarray:
    """:func:`step_weights` of a setting, made once (read-only)."""
    ks, t, _ = _steps(config.horizon, config.check_every, dt, a_max)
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
                  ks, t, ramp_max, w_step, terms, v_reach, has_ceiling):  # pragma: no cover - compiled
    """The compiled pass of :func:`forecast_events` (its rows each on their own, the reach bound ``v_reach``
    aside; its arguments after ``prev``: :func:`compiled_inputs`). Every sum is
    NumPy's order in :func:`predict` and :func:`score`: a 3-vector's squared norm ``(x² + z²) + y²``
    as ``einsum`` adds it, the float32 distances ``(x² + y²) + z²``, steps and cumulative sums in turn."""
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
    reach_r = np.empty(M, np.float32)
    live = np.empty(M, np.int64)
    ego = np.empty((K, 3))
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
            gmin = np.inf
            for k in range(K):
                tk = t[k]
                qx, qy = px + tk * vx, py + tk * vy
                qz = min(max(pz + tk * vz, zlo), zhi)
                q[n_live, k, 0], q[n_live, k, 1], q[n_live, k, 2] = qx, qy, qz
                dx, dy, dz = qx - tk * v0x, qy - tk * v0y, qz - tk * v0z
                g1 = np.sqrt(qx * qx + qz * qz + qy * qy) - v_reach * tk
                g2 = np.sqrt(dx * dx + dz * dz + dy * dy) - 0.5 * a_max * tk * (tk + dt)
                g = max(g1, g2) - rad
                if g < gmin:
                    gmin = g
            if gmin < thresh:
                for k in range(K):
                    for j in range(3):
                        qf[n_live, k, j] = np.float32(q[n_live, k, j])
                reach_r[n_live] = np.float32(ego_r + rad)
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
                    dd = np.sqrt(ax * ax + ay * ay + az * az) - reach_r[i]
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
