"""The manoeuvre family (blocks ``manoeuvre`` and ``gust``): the curriculum's encounters, whose
drones (``manoeuvre``) or birds (``gust``) turn and change speed at random times, where a
constant-velocity forecast from the event list is wrong.

Each such intruder first flies its encounter course straight for a random time
(``first_segment_s``), then a sequence of segments (``segment_s`` long), each with one yaw rate of
its velocity, at most ``max_turn_rate_deg``, and one rate of change of speed, at most
``max_accel``, its speed held in the curriculum's intruder speed range
(:func:`era.world.state.steer`). The segment after the current one is always drawn in advance and
kept in the world's state, so the privileged oracle predicts the motion exactly; the event list
shows only the current velocity. The other intruders move as in the curriculum.
"""

from __future__ import annotations

import numpy as np

from era.codes import BIRD, DRONE
from era.world.sim import World
from era.world.spawners.common import Family
from era.world.spawners.config import MANOEUVRE_BLOCKS, CurriculumConfig, ManoeuvreConfig
from era.world.spawners.curriculum import CurriculumSpawner


class ManoeuvreSpawner:
    """The curriculum's traffic, its drones (or birds) made to manoeuvre as they appear."""

    def __init__(self, config: ManoeuvreConfig | None = None, difficulty: float | None = None):
        self.config = config or ManoeuvreConfig()
        self.traffic = CurriculumSpawner(CurriculumConfig(profile=self.config.profile), difficulty)
        self.kind = DRONE if self.config.kind == "drone" else BIRD

    def reset(self, world: World, rng: np.random.Generator) -> None:
        self.traffic.reset(world, rng)
        self._steer(world, rng)

    def update(self, world: World, rng: np.random.Generator) -> None:
        self.traffic.update(world, rng)
        self._steer(world, rng)

    def _steer(self, world: World, rng: np.random.Generator) -> None:
        """New intruders of the kind start their straight first segment; a manoeuvring one whose
        next segment was taken up draws the one after it."""
        s, cfg, dt = world.state, self.config, world.config.dt
        mv = s.manoeuvre
        on = np.zeros_like(s.active) if mv is None else mv.on
        new = s.active & ~s.pinned & (s.intr_type == self.kind) & ~on
        if new.any():
            b, m = np.nonzero(new)
            first = _steps(rng.uniform(*cfg.first_segment_s, len(b)), dt)
            turn, accel, length = self._segments(rng, len(b), dt)
            lo, hi = self.traffic.config.speed
            world.manoeuvre(b, m, 0.0, 0.0, first, turn, accel, length, lo, hi)
        mv = s.manoeuvre
        if mv is not None:
            due = mv.on & (mv.next_steps == 0)
            if due.any():
                b, m = np.nonzero(due)
                mv.next_turn_rate[b, m], mv.next_accel[b, m], mv.next_steps[b, m] = self._segments(rng, len(b), dt)

    def _segments(self, rng: np.random.Generator, n: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``n`` segments: yaw rate (rad/s), speed change (m/s²) and length (steps)."""
        w = np.deg2rad(self.config.max_turn_rate_deg)
        a = self.config.max_accel
        return (rng.uniform(-w, w, n), rng.uniform(-a, a, n), _steps(rng.uniform(*self.config.segment_s, n), dt))


def _steps(seconds: np.ndarray, dt: float) -> np.ndarray:
    """Durations (s) as whole physics steps, at least one."""
    return np.maximum(np.rint(seconds / dt), 1).astype(np.int64)


def make(name: str, difficulty: float | None = None, config: ManoeuvreConfig | None = None) -> ManoeuvreSpawner:
    """The block ``name`` (``manoeuvre`` or ``gust``), from ``config`` (default: the block's own)."""
    return ManoeuvreSpawner(config or MANOEUVRE_BLOCKS[name], difficulty)


FAMILY = Family(tuple(MANOEUVRE_BLOCKS), make)
