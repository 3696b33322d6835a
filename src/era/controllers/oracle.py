"""The privileged ``oracle`` planner: the ceiling of every benchmark table (DESIGN §6).

**It cheats by design and is never a deployable controller.** Before each decision the episode
runner hands it the world's true state (:class:`era.world.state.Truth`: every intruder's position,
base velocity and oscillation state, the ego's exact state, the world's limits), which no
on-board sensor gives. It exists to say how good a controller could be in a block, and as a
teacher a learner may imitate (with ``sensing_radius`` set to the event trigger's 5 m it plans
only against the intruders an event list would hold, though with their true motion models).

Each decision is a sampling-based receding-horizon search, vectorised over environments ×
candidates × predicted steps × intruders (no loop over any of them):

1. **Candidates**: velocity commands along rings of directions in the goal's heading frame
   (``OracleConfig.elevations_deg`` × ``ring_sizes``, 82 by default) at each of ``speeds``
   (1.5, 3, 5 m/s), plus the nominal velocity (the VPF's attraction), the current velocity
   (hold) and a brake (zero): 249 commands by default.
2. **Prediction**: each command is held over the horizon; the ego tracks it exactly as the world
   steps it (``v ← v + clip(v_cmd − v, a_max·dt)``, ``p ← p + v·dt``, in closed form), and every
   intruder follows its true motion model (constant base velocity plus the bird's sinusoidal
   oscillation, in the world's phase; statics at rest; altitudes held in the band the world keeps
   them in). Intruders that cannot come within the warning distance of any reachable ego position
   are left out first; every physics step of the horizon is checked (the world's metric is per
   step), the distances in float32 relative to the ego.
3. **Score**: per predicted step (weighted ``discount ** t``), the minimum surface distance over
   the intruders and the ground/ceiling planes costs ``collision_cost`` (+ depth) when negative,
   ``warning_cost`` (+ depth) when below the warning distance; then goal distance at the horizon's
   end, the distance to the nominal velocity and (optionally) to the previous command. The
   cheapest candidate is flown; ties go to the earliest (nominal first). No randomness.

Without a truth snapshot (a caller that is not :func:`era.world.rollout.run_episode`, e.g. the contract
test on bare observations) it falls back to the VPF on the observation, counted as ``no_truth``
in :meth:`stats` and flagged in the trace.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from era.config import replace
from era.controllers.base import Controller
from era.controllers.config import OracleConfig, VPFConfig
from era.controllers.vpf import VPFController
from era.errors import InputError
from era.world.actions import nominal_velocity, speed_clip
from era.world.config import WorldConfig
from era.world.events import Observation, validate

#: Candidate kinds, in the order they come first in every candidate set.
NOMINAL, HOLD, BRAKE = 0, 1, 2
_KINDS = ("nominal", "hold", "brake")


def direction_pattern(config: OracleConfig) -> np.ndarray:
    """Unit directions [Nd,3] in a heading frame (forward, left, up): one ring per elevation."""
    rings = []
    for elevation, n in zip(config.elevations_deg, config.ring_sizes):
        e = np.deg2rad(elevation)
        az = 2.0 * np.pi * np.arange(n) / n
        rings.append(np.stack([np.cos(e) * np.cos(az), np.cos(e) * np.sin(az), np.full(n, np.sin(e))], axis=1))
    return np.concatenate(rings)


class OracleController(Controller):
    """Privileged sampling planner on the world's true state; a ceiling, not a controller to deploy.

    Args:
        config: planner settings (horizon, candidates, cost weights).
        sensing_radius: overrides ``config.sensing_radius`` (m); None keeps the config's.
        v_max: commands never exceed this (m/s), nor the world's own limit.
    """

    name = "oracle"
    privileged = True

    def __init__(self, config: OracleConfig | None = None, sensing_radius: float | None = None,
                 v_max: float = WorldConfig().v_max):
        cfg = config or OracleConfig()
        if sensing_radius is not None:
            cfg = replace(cfg, sensing_radius=float(sensing_radius))
        self.config = cfg
        self.v_max = float(v_max)
        self._pattern = direction_pattern(cfg)  # [Nd,3] local
        self._speeds = np.asarray(cfg.speeds, dtype=np.float64)
        self._fallback = VPFController(VPFConfig(nominal=cfg.nominal, v_max=self.v_max))
        self._truth: Any = None
        self._prev: np.ndarray | None = None
        self._counts = {"plans": 0, "no_truth": 0, "infeasible": 0}

    # -- contract ----------------------------------------------------------------------------

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        super().reset(seed, batch_size)
        self._truth = None
        self._prev = None
        self._counts = {"plans": 0, "no_truth": 0, "infeasible": 0}

    def see(self, truth: Any) -> None:
        """Take the true state for the next decision (used once, then dropped)."""
        self._truth = truth

    def stats(self) -> dict[str, int]:
        """Planned decisions, VPF fallbacks for want of a truth snapshot, and decisions where
        every candidate predicted a collision (``infeasible``), since reset."""
        return dict(self._counts)

    def act(self, obs: Observation) -> np.ndarray:
        return self._decide(obs)[0]

    def act_with_trace(self, obs: Observation) -> tuple[np.ndarray, list[dict[str, Any]]]:
        obs = validate(obs)  # the environment's dict too
        cmd, info = self._decide(obs)
        if info is None:
            _, vpf_traces = self._fallback.act_with_trace(obs)
            return cmd, [{**t, "controller": self.name, "fallback": "vpf (no truth snapshot)"} for t in vpf_traces]
        traces = []
        for b in range(obs.batch_size):
            k = int(info["index"][b])
            traces.append({
                "controller": self.name,
                "fallback": None,
                "candidate": k,
                "candidate_kind": _KINDS[k] if k < len(_KINDS) else "sampled",
                "candidates": int(info["n_candidates"]),
                "intruders_considered": int(info["considered"][b]),
                "collision_free_candidates": int(info["free"][b]),
                "predicted_min_clearance": float(info["min_clearance"][b]),
                "cost": float(info["cost"][b]),
                "command": cmd[b].tolist(),
            })
        return cmd, traces

    # -- planning ----------------------------------------------------------------------------

    def _decide(self, obs: Observation) -> tuple[np.ndarray, dict[str, Any] | None]:
        obs = validate(obs)
        truth, self._truth = self._truth, None
        if truth is None:
            self._counts["no_truth"] += obs.batch_size
            return self._fallback.act(obs), None
        if truth.ego_pos.shape[0] != obs.batch_size:
            raise InputError(f"truth: snapshot of {truth.ego_pos.shape[0]} environments for an observation of "
                             f"{obs.batch_size}")
        cmd, info = self.plan(truth)
        self._counts["plans"] += obs.batch_size
        self._counts["infeasible"] += int((info["free"] == 0).sum())
        return cmd, info

    def candidates(self, truth: Any) -> np.ndarray:
        """The candidate commands [B,C,3] (m/s): nominal, hold, brake, then the sampled rings."""
        B = truth.ego_pos.shape[0]
        v_lim = min(self.v_max, float(truth.v_max))
        g = truth.goal - truth.ego_pos
        yaw = np.arctan2(g[:, 1], g[:, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        zero = np.zeros(B)
        fwd = np.stack([c, s, zero], axis=1)
        left = np.stack([-s, c, zero], axis=1)
        up = np.tile([0.0, 0.0, 1.0], (B, 1))
        frame = np.stack([fwd, left, up], axis=1)  # [B,3,3]
        dirs = np.einsum("dj,bjk->bdk", self._pattern, frame)  # [B,Nd,3]
        sampled = (self._speeds[None, :, None, None] * dirs[:, None]).reshape(B, -1, 3)
        nominal = nominal_velocity(g, self.config.nominal)
        fixed = np.stack([nominal, truth.ego_vel, np.zeros((B, 3))], axis=1)
        return speed_clip(np.concatenate([fixed, sampled], axis=1), v_lim)

    def predict(self, truth: Any, cmds: np.ndarray) -> dict[str, np.ndarray]:
        """Predict every command [B,C,3] held over the horizon against the true motion of every body.

        Returns:
            ``steps`` [K] (the predicted physics steps checked), ``t`` [K] (s), ``ego`` [B,K,C,3]
            (ego position relative to the current one, m), ``clearance`` [B,K,C] (min surface
            distance over the intruders that matter and the ground/ceiling planes, less the
            margin, m) and ``considered`` [B] (intruders that can matter).
        """
        cfg = self.config
        dt, a_max = float(truth.dt), float(truth.a_max)
        p0, v0 = truth.ego_pos, truth.ego_vel
        n_steps = max(1, int(round(cfg.horizon / dt)))
        ks = np.arange(cfg.check_every, n_steps + 1, cfg.check_every)
        if ks[-1] != n_steps:
            ks = np.append(ks, n_steps)
        t = ks * dt  # [K]

        # ego: v_j = v0 + min(j·a·dt, |Δ|)·û, p_k = p0 + dt·(k·v0 + Σ_{j≤k} min(j·a·dt, |Δ|)·û)
        delta = cmds - v0[:, None, :]
        dn = np.sqrt(np.einsum("bck,bck->bc", delta, delta))
        u = delta / np.maximum(dn, 1e-12)[..., None]
        ramp = np.minimum(np.arange(1, n_steps + 1) * (a_max * dt), dn[..., None])  # [B,C,N]
        S = np.cumsum(ramp, axis=2)[:, :, ks - 1]  # [B,C,K]
        ego = dt * (ks[None, :, None, None] * v0[:, None, None, :]
                    + S.transpose(0, 2, 1)[..., None] * u[:, None, :, :])  # [B,K,C,3] relative to p0

        # intruders: true motion, relative to p0; only those that can matter
        rel0 = truth.intr_pos - p0[:, None, :]  # [B,M,3]
        live = truth.active.copy()
        if cfg.sensing_radius is not None:
            live &= np.einsum("bmk,bmk->bm", rel0, rel0) < cfg.sensing_radius ** 2
        q = rel0[:, None] + t[None, :, None, None] * truth.intr_base_vel[:, None]  # [B,K,M,3]
        if truth.oscillating:
            wt = truth.intr_omega[:, None, :] * t[None, :, None]  # [B,K,M]
            sin_t = truth.osc_sin[:, None] * np.cos(wt) + truth.osc_cos[:, None] * np.sin(wt)
            q = q + (truth.intr_amp[:, None] * (sin_t - truth.osc_sin[:, None]))[..., None] * truth.intr_lat[:, None]
        # the world holds intruders inside their altitude band (off the ground, below a ceiling)
        z0 = p0[:, 2:3]
        q[..., 2] = np.clip(q[..., 2], (truth.intr_z_min - z0)[:, None], (truth.intr_z_max - z0)[:, None])
        # an intruder matters if it can come within the warning distance of a reachable ego position:
        # ‖p_k − p0‖ ≤ v_max·t and ‖p_k − p0 − v0·t‖ ≤ a_max·t·(t + dt)/2 (the discrete tracking)
        v_reach = max(self.v_max, float(truth.v_max), float(np.sqrt((v0 * v0).sum(axis=1)).max()))
        drift = q - t[None, :, None, None] * v0[:, None, None, :]
        gap = np.maximum(np.sqrt(np.einsum("bkmj,bkmj->bkm", q, q)) - v_reach * t[None, :, None],
                         np.sqrt(np.einsum("bkmj,bkmj->bkm", drift, drift))
                         - (0.5 * a_max * t * (t + dt))[None, :, None]) - truth.intr_radius[:, None]
        live &= gap.min(axis=1) < truth.ego_radius + truth.warning_distance + cfg.margin
        n_live = live.sum(axis=1)
        Mp = int(n_live.max(initial=0))

        # min surface distance per candidate and predicted step over the intruders that matter
        # (‖e − q‖² expanded into one batched product; float32, the positions being relative to p0)
        if Mp:
            order = np.argsort(~live, axis=1, kind="stable")[:, :Mp]  # [B,Mp] live slots first
            qs = np.take_along_axis(q, order[:, None, :, None], axis=2).astype(np.float32)  # [B,K,Mp,3]
            reach_r = truth.ego_radius + np.take_along_axis(truth.intr_radius, order, axis=1)
            reach_r = np.where(np.take_along_axis(live, order, axis=1), reach_r, -np.inf).astype(np.float32)
            e32 = ego.astype(np.float32)
            d2 = np.matmul(qs, e32.transpose(0, 1, 3, 2))  # [B,K,Mp,C]: candidates innermost, so the
            d2 *= -2.0  # reduction over intruders below runs along whole rows
            d2 += np.einsum("bkmj,bkmj->bkm", qs, qs)[..., None]
            d2 += np.einsum("bkcj,bkcj->bkc", e32, e32)[:, :, None, :]
            np.maximum(d2, 0.0, out=d2)
            np.sqrt(d2, out=d2)
            d2 -= reach_r[:, None, :, None]
            d = d2.min(axis=2).astype(np.float64)  # [B,K,C]
        else:
            d = np.full(ego.shape[:3], np.inf)
        z = p0[:, None, None, 2] + ego[..., 2]
        if truth.ground:
            d = np.minimum(d, z - truth.ego_radius)
        if truth.ceiling is not None:
            d = np.minimum(d, truth.ceiling - z - truth.ego_radius)
        return {"steps": ks, "t": t, "ego": ego, "clearance": d - cfg.margin, "considered": n_live}

    def plan(self, truth: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """Score every candidate against the predicted motion of every body; the best commands [B,3]."""
        cfg = self.config
        B = truth.ego_pos.shape[0]
        p0 = truth.ego_pos
        cmds = self.candidates(truth)  # [B,C,3]
        C = cmds.shape[1]
        pred = self.predict(truth, cmds)
        ks, t, ego, d = pred["steps"], pred["t"], pred["ego"], pred["clearance"]
        wd = float(truth.warning_distance)
        w = (cfg.discount ** t * np.diff(np.concatenate([[0], ks])))[None, :, None]  # physics steps per check
        per_step = (cfg.collision_cost * (d < 0.0) + cfg.collision_depth_cost * np.maximum(-d, 0.0)
                    + cfg.warning_cost * (d < wd) + cfg.warning_depth_cost * np.maximum(wd - d, 0.0))
        safety = (w * per_step).sum(axis=1)  # [B,C]
        end = ego[:, -1] - (truth.goal - p0)[:, None, :]
        goal_left = np.sqrt(np.einsum("bck,bck->bc", end, end))
        nominal = cmds[:, NOMINAL:NOMINAL + 1]
        off_nominal = np.sqrt(np.einsum("bck,bck->bc", cmds - nominal, cmds - nominal))
        cost = safety + cfg.progress_cost * goal_left + cfg.nominal_cost * off_nominal
        if cfg.smoothness_cost and self._prev is not None and self._prev.shape == (B, 3):
            jump = cmds - self._prev[:, None, :]
            cost = cost + cfg.smoothness_cost * np.sqrt(np.einsum("bck,bck->bc", jump, jump))
        best = np.argmin(cost, axis=1)
        rows = np.arange(B)
        cmd = cmds[rows, best]
        self._prev = cmd.copy()
        info = {
            "index": best, "n_candidates": C, "considered": pred["considered"],
            "free": (d.min(axis=1) >= 0.0).sum(axis=1),
            "min_clearance": d[rows, :, best].min(axis=1), "cost": cost[rows, best],
        }
        return cmd, info
