"""What a forecast sees: the bodies around the ego, in its frame, and how each moves.

One :class:`Scene` from either source: the world's true state for the privileged oracle
(:func:`scene_from_truth`: every intruder's base velocity, oscillation, manoeuvres and pursuit,
exactly), or the event list alone for the deployable planner and ERA's verification
(:func:`scene_from_events`): each listed body keeps its listed velocity (``Δv + v_ego``; statics at
rest), the ground and ceiling events give the planes, radii come from the type code, and the ego's
altitude from the ground event (without one the ego is at least the sensing radius up, and the
forecast puts it there: the nearest the ground can be).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from era.codes import GROUND, STATIC
from era.config import cached_by_identity
from era.world.config import EventConfig, WorldConfig
from era.world.events import REL_POS, REL_VEL, TYPE, Observation
from era.world.sim import altitude_bands
from era.world.state import Manoeuvres, Pursuit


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


@cached_by_identity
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
