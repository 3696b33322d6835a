"""Imperfect perception: a seeded, vectorised transform of the world state between the world and
the controller (``era bench --perception clean|noisy|degraded``).

The episode runner (:func:`era.world.rollout.run_episode`) builds the controller's event list from
:meth:`Perception.perceive` of the true state instead of the true state itself; the world, its
collisions and the metrics' engaged steps stay on the truth. Per step, in this order:

1. detections are taken from the true intruders, plus at most one phantom drone (probability
   ``false_positive``, uniform within ``false_positive_range`` of the ego, a random velocity up to
   3 m/s) in one extra slot;
2. those outside the field of view (``fov_deg`` about the ego's heading) are not seen;
3. each is missed with probability ``dropout``;
4. positions and velocities get Gaussian noise of std ``a + b·range`` (``position_noise`` +
   ``position_noise_per_m``·d, likewise for the velocity);
5. the controller gets the detections of ``latency`` steps ago (absolute positions and velocities
   as perceived then, seen from the ego's current position; the ego's own velocity and goal offset
   are current: they come from its navigation, not from the detector).

Every array of a batch is drawn at once; no loop over environments or intruders.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from era.codes import DRONE
from era.errors import UnknownNameError
from era.seeding import derive_seed
from era.world.config import PERCEPTION_PRESETS, PerceptionConfig

#: Fastest phantom (m/s).
PHANTOM_SPEED = 3.0


@dataclass(frozen=True)
class PerceivedState:
    """What :func:`era.world.events.observe` reads: the ego's true terms and the perceived intruders
    ([B,M+1,...]: the world's slots plus one phantom slot)."""

    ego_pos: np.ndarray  # [B,3]
    ego_vel: np.ndarray  # [B,3]
    goal: np.ndarray  # [B,3]
    intr_pos: np.ndarray  # [B,M+1,3]
    intr_vel: np.ndarray  # [B,M+1,3]
    intr_type: np.ndarray  # [B,M+1] int8
    active: np.ndarray  # [B,M+1] bool: detected this step
    ground: bool = False
    ceiling: float | None = None


def perception_preset(name: str) -> PerceptionConfig:
    """A named preset of :data:`era.world.config.PERCEPTION_PRESETS`."""
    if name not in PERCEPTION_PRESETS:
        raise UnknownNameError("perception", name, list(PERCEPTION_PRESETS))
    return PERCEPTION_PRESETS[name]


class Perception:
    """The seeded sensor model of :class:`PerceptionConfig`; reset once per episode."""

    def __init__(self, config: PerceptionConfig | None = None):
        self.config = config or PerceptionConfig()
        self.rng = np.random.default_rng(0)
        self._history: deque = deque(maxlen=self.config.latency + 1)

    def reset(self, seed: int) -> None:
        """Start an episode: a generator derived from the episode's seed, an empty latency buffer."""
        self.rng = np.random.default_rng(derive_seed(seed, "perception"))
        self._history = deque(maxlen=self.config.latency + 1)

    def perceive(self, state) -> PerceivedState:
        """The perceived state of a world state (any object with the WorldState's arrays)."""
        cfg, rng = self.config, self.rng
        B, M = state.active.shape
        ego_p, ego_v = state.ego_pos, state.ego_vel
        # 1. true intruders plus one phantom slot
        pos = np.empty((B, M + 1, 3))
        vel = np.empty((B, M + 1, 3))
        pos[:, :M], vel[:, :M] = state.intr_pos, state.intr_vel
        kind = np.empty((B, M + 1), dtype=np.int8)
        kind[:, :M], kind[:, M] = state.intr_type, DRONE
        seen = np.empty((B, M + 1), dtype=bool)
        seen[:, :M] = state.active
        seen[:, M] = rng.random(B) < cfg.false_positive
        pos[:, M] = ego_p + _in_ball(rng, B, cfg.false_positive_range)
        vel[:, M] = _in_ball(rng, B, PHANTOM_SPEED)
        rel = pos - ego_p[:, None, :]
        rng_m = np.sqrt(np.einsum("bmk,bmk->bm", rel, rel))
        # 2. field of view about the heading
        if cfg.fov_deg < 360.0:
            speed = np.linalg.norm(ego_v, axis=1, keepdims=True)
            goal = state.goal - ego_p
            heading = np.where(speed > 0.5, ego_v / np.maximum(speed, 1e-12),
                               goal / np.maximum(np.linalg.norm(goal, axis=1, keepdims=True), 1e-12))
            cos = np.einsum("bmk,bk->bm", rel, heading) / np.maximum(rng_m, 1e-12)
            seen &= cos >= np.cos(np.deg2rad(cfg.fov_deg / 2.0))
        # 3. missed detections
        if cfg.dropout > 0:
            seen &= rng.random((B, M + 1)) >= cfg.dropout
        # 4. range-dependent Gaussian noise
        if cfg.position_noise > 0 or cfg.position_noise_per_m > 0:
            pos += rng.normal(size=(B, M + 1, 3)) * (cfg.position_noise + cfg.position_noise_per_m * rng_m)[..., None]
        if cfg.velocity_noise > 0 or cfg.velocity_noise_per_m > 0:
            vel += rng.normal(size=(B, M + 1, 3)) * (cfg.velocity_noise + cfg.velocity_noise_per_m * rng_m)[..., None]
        # 5. latency: the detections of `latency` steps ago (the oldest kept while the buffer fills)
        self._history.append((pos, vel, kind, seen))
        pos, vel, kind, seen = self._history[0]
        return PerceivedState(ego_pos=ego_p, ego_vel=ego_v, goal=state.goal, intr_pos=pos, intr_vel=vel,
                              intr_type=kind, active=seen, ground=bool(getattr(state, "ground", False)),
                              ceiling=getattr(state, "ceiling", None))


def _in_ball(rng: np.random.Generator, n: int, radius: float) -> np.ndarray:
    """``n`` points uniform in a ball of ``radius`` about the origin [n,3]."""
    d = rng.normal(size=(n, 3))
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return d * (radius * rng.random(n) ** (1.0 / 3.0))[:, None]


def make_perception(name_or_config: str | PerceptionConfig | None) -> Perception | None:
    """A :class:`Perception` for a preset name or a config; ``None`` for clean perception (nothing to do)."""
    cfg = perception_preset(name_or_config) if isinstance(name_or_config, str) else name_or_config
    if cfg is None or cfg.clean:
        return None
    return Perception(cfg)


__all__ = ["PHANTOM_SPEED", "PerceivedState", "Perception", "make_perception", "perception_preset"]
