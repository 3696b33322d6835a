"""What every spawner family shares: the family record the registry lists, slot picking, heading
frames and the bird draws, and a composite that runs several spawners on one world.

Spawners work on whole batches: the slots to refill are found with array masks and every new
intruder of a step is drawn in one vectorised call. They keep to the world's altitude band
(:meth:`World.altitude_band`), by geometry where they can, so that an encounter still realises
its intended time and clearance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from era.codes import BIRD
from era.errors import ConfigError
from era.world.config import WorldConfig
from era.world.geometry import cross, unit
from era.world.sim import Spawner, World

UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Family:
    """A scenario family as the registry lists it."""

    names: tuple[str, ...]
    """The spawner names it answers to (``UAVAvoidEnv(spawner=...)``, ``era bench --blocks``)."""
    make: Callable[[str, float | None, Any], Spawner | None]
    """``make(name, difficulty, config)``: a fresh spawner; ``config`` is the family's own config (None: its default)."""
    block: bool = True
    """Its names are benchmark blocks (``BenchConfig.blocks``)."""


def heading_basis(h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal frames (forward, left, up) [n,3] each, from forward directions ``h`` [n,3]."""
    f = unit(h)
    left = unit(cross(UP, f), np.array([0.0, 1.0, 0.0]))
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


def bird_params(rng: np.random.Generator, kind: np.ndarray, amp_range, freq_range):
    """Oscillation amplitude (m), frequency (Hz) and phase of ``kind`` [n] intruders: birds drawn
    from the ranges, others 0; the phase is drawn for every one (the draws stay in step)."""
    n = len(kind)
    is_bird = kind == BIRD
    amp = np.where(is_bird, rng.uniform(*amp_range, size=n), 0.0)
    freq = np.where(is_bird, rng.uniform(*freq_range, size=n), 0.0)
    phase = rng.uniform(0.0, 2.0 * np.pi, size=n)
    return amp, freq, phase


def check_capacity(world_cfg: WorldConfig, wanted: int, field_name: str) -> None:
    """Refuse a spawner that wants more intruders than the world has slots."""
    if wanted > world_cfg.max_intruders:
        raise ConfigError(field_name, wanted, f"at most max_intruders = {world_cfg.max_intruders} intruders")


class CompositeSpawner:
    """Several spawners on one world, called in order (``fork-dense``: forks, then the curriculum)."""

    def __init__(self, *spawners):
        self.spawners = spawners

    def reset(self, world: World, rng: np.random.Generator) -> None:
        for sp in self.spawners:
            sp.reset(world, rng)

    def update(self, world: World, rng: np.random.Generator) -> None:
        for sp in self.spawners:
            sp.update(world, rng)
