"""The virtual-potential-field teacher (Khatib), batched over environments.

``v = clip(v_nominal + Σ_i g/d_i² · (−Δp̂_i) + Σ_planes g_p/h² · n̂ + push, v_max)``: attraction
toward the goal, repulsion from every intruder within the sensing radius (``d``: centre
distance), repulsion straight away from the ground (``n̂`` up) or a ceiling (``n̂`` down), ``h``
the ego centre's distance to the plane (``g_p = ground_gain``; a plane's event is typed, so the
push keeps its direction even once the ego is through the plane), and a tangential push,
proportional to the intruders' repulsion, when the command has almost no component across the
nearest intruder's bearing (the head-on dead-lock a pure potential field falls into; planes
take no part in it). ``VPFConfig.paper()`` is the authors' field, blind to the planes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from era.codes import GROUND
from era.controllers.base import Controller
from era.world.actions import nominal_velocity, speed_clip
from era.world.config import VPFConfig
from era.world.events import REL_POS, TYPE, Observation
from era.world.geometry import cross, norm

_UP = np.array([0.0, 0.0, 1.0])
_X = np.array([1.0, 0.0, 0.0])


class VPFController(Controller):
    """The expert teacher; deterministic, no state between steps."""

    name = "vpf"

    def __init__(self, config: VPFConfig | None = None, name: str = "vpf"):
        self.config = config or VPFConfig()
        self.v_max = self.config.v_max
        self.name = name

    def _terms(self, obs: Observation) -> dict[str, np.ndarray]:
        cfg = self.config
        att = nominal_velocity(obs.goal_delta, cfg.nominal)
        B, K = obs.mask.shape
        if K == 0:
            zero = np.zeros((B, 3))
            return {"attraction": att, "repulsion": zero, "push": zero, "per_event": np.zeros((B, 0, 3)),
                    "command": speed_clip(att, cfg.v_max), "deadlock": np.zeros(B, dtype=bool), "planes": zero}
        dp = obs.events[..., REL_POS]
        kind = obs.events[..., TYPE]
        plane = obs.mask & (kind >= GROUND)
        raw_d = np.sqrt(np.einsum("bkj,bkj->bk", dp, dp))
        d = np.maximum(raw_d, cfg.min_distance)
        live = obs.mask & ~plane & (raw_d < cfg.sensing_radius)
        away = np.where((raw_d > 1e-9)[..., None], -dp / np.maximum(raw_d, 1e-12)[..., None], -_X)
        per_event = away * (np.where(live, cfg.repulsion_gain / d**2, 0.0))[..., None]
        rep_intruders = per_event.sum(axis=1)
        # planes: h = the ego centre's distance to the plane (negative once through it), pushed along its normal
        up = np.where(kind == GROUND, 1.0, -1.0)
        h = -up * dp[..., 2]
        plane_live = plane & (h < cfg.sensing_radius)
        lift = np.where(plane_live, cfg.ground_gain / np.maximum(h, cfg.min_distance) ** 2, 0.0) * up
        per_event = np.where(plane[..., None], 0.0, per_event)
        per_event[..., 2] += lift
        planes = np.zeros((B, 3))
        planes[:, 2] = lift.sum(axis=1)
        rep = rep_intruders + planes
        v = att + rep
        # dead-lock: almost no velocity across the bearing of the nearest live threat
        near = np.argmin(np.where(live, d, np.inf), axis=1)
        u = -np.take_along_axis(away, near[:, None, None], axis=1)[:, 0]
        v_lat = v - np.einsum("bk,bk->b", v, u)[:, None] * u
        lat_speed = norm(v_lat)
        side = cross(u, _UP)
        side_n = norm(side)[:, None]
        side = np.where(side_n > 1e-6, side / np.maximum(side_n, 1e-12), cross(u, _X))
        side = np.where((lat_speed > 1e-6)[:, None], v_lat / np.maximum(lat_speed, 1e-12)[:, None], side)
        rep_mag = norm(rep_intruders)
        deadlock = live.any(axis=1) & (lat_speed < cfg.deadlock_speed)
        push = np.where(deadlock[:, None], side * (cfg.tangential_gain * rep_mag)[:, None], 0.0)
        return {"attraction": att, "repulsion": rep, "push": push, "per_event": per_event,
                "command": speed_clip(v + push, cfg.v_max), "deadlock": deadlock, "planes": planes}

    def _act(self, obs: Observation) -> np.ndarray:
        return self._terms(obs)["command"]

    def _act_with_trace(self, obs: Observation) -> tuple[np.ndarray, list[dict[str, Any]]]:
        t = self._terms(obs)
        traces = []
        for b in range(obs.batch_size):
            k = obs.mask[b]
            traces.append({
                "controller": self.name,
                "attraction": t["attraction"][b].tolist(),
                "repulsion": t["repulsion"][b].tolist(),
                "plane_repulsion": t["planes"][b].tolist(),
                "tangential_push": t["push"][b].tolist(),
                "deadlock": bool(t["deadlock"][b]),
                "events": [
                    {"type": int(e[0]), "rel_pos": e[REL_POS].tolist(), "repulsion": r.tolist()}
                    for e, r in zip(obs.events[b][k], t["per_event"][b][k])
                ],
                "command": t["command"][b].tolist(),
            })
        return t["command"], traces
