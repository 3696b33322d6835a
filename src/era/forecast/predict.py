"""The prediction and its cost: every candidate command held over the horizon against every body's motion.

:func:`predict` holds each candidate on a :class:`~era.forecast.scene.Scene`; the ego tracks it
exactly as the world steps it (``v ← v + clip(v_cmd − v, a_max·dt)``, ``p ← p + v·dt``, in closed
form) and every physics step is checked. :func:`score` turns the predicted clearances into the
planner's cost (:class:`~era.forecast.config.SearchConfig`'s weights). Everything is batched over
environments × candidates × predicted steps × bodies; no loop over any of them. This NumPy path is
the definition (and the oracle's, whose truth oscillates, manoeuvres and pursues);
:mod:`era.forecast.kernels` is its compiled twin on event lists.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from era.forecast.config import SearchConfig
from era.forecast.scene import Scene
from era.world.state import keep_in_band, pursue, steer

#: ``Prediction.body`` codes for the planes (bodies are indexed 0, 1, ... by their slot or event row).
BODY_GROUND, BODY_CEILING, BODY_NONE = -1, -2, -3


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
    ks, t, ramp_max = checked_steps(config.horizon, config.check_every, dt, a_max)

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
def checked_steps(horizon: float, check_every: int, dt: float, a_max: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def step_weights(discount: float, ks: np.ndarray, t: np.ndarray) -> np.ndarray:
    """[K] the safety cost's weight per checked step: ``discount ** t`` times the physics steps it stands for."""
    return discount ** t * np.diff(np.concatenate([[0], ks]))
