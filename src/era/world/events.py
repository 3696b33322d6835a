"""Event lists: what a controller sees of the world.

An event ``e_i = [c_i, Δp_i (3), Δv_i (3), v_ego (3), Δg (3)]`` describes one intruder that a
trigger fired on, or one plane of the world: the ground (``c = GROUND = 3``) enters as its point
nearest the ego, straight below it, at rest: ``Δp = (0, 0, −z_ego)``, ``Δv = −v_ego``, once the ego
centre's altitude is below the sensing radius (a ceiling at height ``H``: ``c = CEILING = 4``,
``Δp = (0, 0, H − z_ego)``, once ``H − z_ego`` is below it). Through a plane, ``Δp`` keeps its
sign convention (the ground's ``Δp`` points up while the ego is below z = 0), and the event
stays in the list. The semantic trigger looks at intruders only.

A batch of lists is padded into ``events [B,K,13]`` with ``mask [B,K]``, nearest first (a
plane's distance: the ego centre's distance to it); ``K = 0`` (nothing in range anywhere) is a
legal, empty batch. Nothing downstream may depend on the order of the valid events.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numba
import numpy as np

from era.codes import CEILING, EVENT_DIM, EVENT_TYPES, GROUND, MAX_MAGNITUDE
from era.errors import InputError
from era.world.config import EventConfig
from era.world.triggers import Trigger, TriggerContext, triggers_from_config

#: Column slices of an event vector.
TYPE, REL_POS, REL_VEL, EGO_VEL, GOAL = 0, slice(1, 4), slice(4, 7), slice(7, 10), slice(10, 13)


@dataclass(frozen=True)
class Observation:
    """A batch of padded event lists plus the ego terms a controller needs when a list is empty.

    Attributes:
        events: [B,K,13] event vectors, padded rows all zero.
        mask: [B,K] bool, true for real events.
        ego_velocity: [B,3] ego velocity (m/s).
        goal_delta: [B,3] goal minus ego position (m).
    """

    events: np.ndarray
    mask: np.ndarray
    ego_velocity: np.ndarray
    goal_delta: np.ndarray

    @property
    def batch_size(self) -> int:
        return self.events.shape[0]

    @property
    def counts(self) -> np.ndarray:
        """[B] number of events in each list."""
        return self.mask.sum(axis=1)

    @property
    def intruder_mask(self) -> np.ndarray:
        """[B,K] bool, true for real events of intruders (not the ground or a ceiling)."""
        return intruder_mask(self.events, self.mask)


def make_observation(events, mask, ego_velocity, goal_delta) -> Observation:
    """Validate and wrap arrays as an :class:`Observation`; malformed input raises InputError.

    Shapes are checked first, then every value at once (finite, within ``MAX_MAGNITUDE``, padding
    all zero, type codes legal) in a few array reductions; only input that fails that is searched
    for the first problem to name.
    """
    ev = np.asarray(events, dtype=np.float64)
    mk = np.asarray(mask)
    if ev.ndim != 3 or ev.shape[2] != EVENT_DIM:
        raise InputError(f"events: expected shape [B, K, {EVENT_DIM}], got {list(ev.shape)}")
    B, K = ev.shape[:2]
    if mk.shape != (B, K):
        raise InputError(f"mask: expected shape {[B, K]} to match events, got {list(mk.shape)}")
    if mk.dtype != bool:
        if not np.isin(mk, (0, 1)).all():
            raise InputError("mask: expected booleans (or 0/1)")
        mk = mk.astype(bool)
    ego = np.asarray(ego_velocity, dtype=np.float64)
    goal = np.asarray(goal_delta, dtype=np.float64)
    for name, a in (("ego_velocity", ego), ("goal_delta", goal)):
        if a.shape != (B, 3):
            raise InputError(f"{name}: expected shape {[B, 3]}, got {list(a.shape)}")
    if not _plausible(ev, mk, ego, goal):
        _raise_first_problem(ev, mk, ego, goal)
    return Observation(ev, mk, ego, goal)


#: The legal type codes, as column 0 holds them.
_CODES = np.asarray(EVENT_TYPES, dtype=np.float64)


def _plausible(ev: np.ndarray, mk: np.ndarray, ego: np.ndarray, goal: np.ndarray) -> bool:
    """Every value finite and within MAX_MAGNITUDE (a NaN fails ``<=``), padding zero, codes legal: one
    compiled pass over the arrays (C order, as the kernel is compiled for)."""
    c = np.ascontiguousarray
    return _plausible_rows(c(ev), c(mk), c(ego), c(goal), MAX_MAGNITUDE, _CODES)


@numba.njit(cache=True, nogil=True)
def _plausible_rows(ev, mk, ego, goal, bound, codes):  # pragma: no cover - compiled
    """:func:`_plausible`'s checks, value by value (comparisons only: a NaN fails ``<=``)."""
    for a in (ego, goal):
        for b in range(a.shape[0]):
            for j in range(a.shape[1]):
                if not abs(a[b, j]) <= bound:
                    return False
    B, K, E = ev.shape
    for b in range(B):
        for k in range(K):
            for j in range(E):
                if not abs(ev[b, k, j]) <= bound:
                    return False
            if mk[b, k]:
                legal = False
                for code in codes:
                    legal = legal or ev[b, k, 0] == code
                if not legal:
                    return False
            else:
                for j in range(E):
                    if ev[b, k, j] != 0.0:
                        return False
    return True


def _raise_first_problem(ev: np.ndarray, mk: np.ndarray, ego: np.ndarray, goal: np.ndarray) -> None:
    """Raise the InputError that names the first value :func:`_plausible` refused."""
    for name, a in (("ego_velocity", ego), ("goal_delta", goal)):
        if not np.isfinite(a).all():
            raise InputError(f"{name}: contains NaN or inf")
        if np.abs(a).max(initial=0.0) > MAX_MAGNITUDE:
            raise InputError(f"{name}: |value| {np.abs(a).max():.3g} exceeds {MAX_MAGNITUDE:g} (not a physical scene)")
    if not np.isfinite(ev).all():
        b, k, j = np.argwhere(~np.isfinite(ev))[0]
        raise InputError(f"events: non-finite value at [env {b}, event {k}, column {j}]")
    if np.abs(ev).max(initial=0.0) > MAX_MAGNITUDE:
        b, k, j = np.argwhere(np.abs(ev) > MAX_MAGNITUDE)[0]
        raise InputError(f"events: |value| {abs(ev[b, k, j]):.3g} at [env {b}, event {k}, column {j}] exceeds "
                         f"{MAX_MAGNITUDE:g} (not a physical scene)")
    if np.any(ev[~mk] != 0.0):
        b, k = np.argwhere(~mk & np.any(ev != 0.0, axis=2))[0]
        raise InputError(f"mask: event [env {b}, row {k}] is masked out but holds non-zero data")
    codes = ev[..., TYPE][mk]
    bad = sorted(set(codes[~np.isin(codes, EVENT_TYPES)].tolist()))[:5]
    raise InputError(f"events: type code (column 0) must be one of {', '.join(map(str, EVENT_TYPES))} "
                     f"(drone, bird, static, ground, ceiling), got {bad}")


def intruder_mask(events: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """[B,K] bool: the real events that are intruders (type below GROUND), not planes."""
    return np.asarray(mask, dtype=bool) & (np.asarray(events)[..., TYPE] < GROUND)


def plane_mask(events: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """[B,K] bool: the real events that are the ground or a ceiling."""
    return np.asarray(mask, dtype=bool) & (np.asarray(events)[..., TYPE] >= GROUND)


def validate(obs: Observation | Mapping) -> Observation:
    """Re-check an Observation built by hand (``Controller.act`` calls this once before acting); the
    Gymnasium environment's observation dict is converted, and so checked, by :func:`as_observation`."""
    if isinstance(obs, Observation):
        return make_observation(obs.events, obs.mask, obs.ego_velocity, obs.goal_delta)
    return as_observation(obs)


#: The keys of ``era/UAVAvoid-v0``'s ``observation="events"`` dict.
OBSERVATION_KEYS = ("events", "mask", "ego_velocity", "goal_delta")


def as_observation(obs: Observation | Mapping) -> Observation:
    """An :class:`Observation` from what a caller holds: an Observation as it is, or the
    environment's observation dict (``events [K,13]``, ``mask [K]`` 0/1, ``ego_velocity [3]``,
    ``goal_delta [3]``; or a batch of them, each with a leading B axis) as a validated batch.
    Anything else raises InputError naming the field."""
    if isinstance(obs, Observation):
        return obs
    if not isinstance(obs, Mapping):
        raise InputError(f"observation: expected an era.world.events.Observation or the environment's observation dict, "
                         f"got {type(obs).__name__}")
    missing = [k for k in OBSERVATION_KEYS if k not in obs]
    if missing:
        raise InputError(f"observation: the dict lacks {', '.join(missing)} (use the environment's "
                         f"observation='events', not 'nearest')")
    events = np.asarray(obs["events"], dtype=np.float64)
    single = events.ndim == 2
    parts = [np.asarray(obs[k]) for k in OBSERVATION_KEYS]
    if single:
        parts = [p[None] for p in parts]
    events, mask, ego, goal = parts
    if mask.dtype != bool:
        mask = np.asarray(mask, dtype=np.float64)
        if not np.isin(mask, (0.0, 1.0)).all():
            raise InputError("mask: expected booleans (or 0/1)")
        mask = mask.astype(bool)
    return make_observation(events, mask, ego, goal)


def from_lists(lists: list[np.ndarray], ego_velocity, goal_delta) -> Observation:
    """Pad ragged event lists (each [n_i,13], n_i may be 0) into a validated Observation."""
    B = len(lists)
    arrays = [np.asarray(e, dtype=np.float64).reshape(-1, EVENT_DIM) if np.size(e) else np.zeros((0, EVENT_DIM))
              for e in lists]
    K = max((a.shape[0] for a in arrays), default=0)
    events = np.zeros((B, K, EVENT_DIM))
    mask = np.zeros((B, K), dtype=bool)
    for b, a in enumerate(arrays):  # boundary conversion of user lists, not a hot path
        events[b, : len(a)] = a
        mask[b, : len(a)] = True
    return make_observation(events, mask, ego_velocity, goal_delta)


class _StateLike(Protocol):
    ego_pos: np.ndarray
    ego_vel: np.ndarray
    goal: np.ndarray
    intr_pos: np.ndarray
    intr_vel: np.ndarray
    intr_type: np.ndarray
    active: np.ndarray
    # optional (read with defaults False / None): ground: bool, ceiling: float | None


def plane_bodies(state: _StateLike, radius: float) -> tuple[np.ndarray, ...]:
    """The world's planes as pseudo-bodies beside the intruders: ``(rel_pos [B,P,3], rel_vel [B,P,3],
    type [B,P], distance [B,P], fired [B,P])`` for P = 0, 1 or 2 planes (ground, then ceiling).

    ``distance`` is the ego centre's distance to the plane (0 once through it), the sort key of
    the nearest-first padding; ``fired``: that distance (signed) is below ``radius``.
    """
    ground, ceiling = bool(getattr(state, "ground", False)), getattr(state, "ceiling", None)
    z = state.ego_pos[:, 2]
    B = len(z)
    gaps, codes = [], []
    if ground:
        gaps.append(-z)  # Δp_z of the ground's nearest point
        codes.append(GROUND)
    if ceiling is not None:
        gaps.append(float(ceiling) - z)
        codes.append(CEILING)
    P = len(codes)
    rel_pos = np.zeros((B, P, 3))
    if P:
        rel_pos[..., 2] = np.stack(gaps, axis=1)
    signed = rel_pos[..., 2] * np.where(np.array(codes) == GROUND, -1.0, 1.0)  # ego-to-plane clearance
    rel_vel = np.broadcast_to(-state.ego_vel[:, None, :], (B, P, 3))
    kind = np.broadcast_to(np.array(codes, dtype=np.int8), (B, P))
    return rel_pos, rel_vel, kind, np.maximum(signed, 0.0), signed < radius


def observe(state: _StateLike, config: EventConfig | None = None,
            triggers: tuple[Trigger, ...] | None = None) -> Observation:
    """Extract the padded event batch of a world state (any object with the state's arrays).

    Args:
        state: ego and intruder arrays ([B,3] and [B,M,...]); its ``ground`` / ``ceiling`` (a
            WorldState's, from the WorldConfig) add the planes' events.
        config: event settings: the default triggers, and the sensing radius the planes use.
        triggers: override the intruder triggers; an intruder enters if any trigger fires.
    """
    config = config or EventConfig()
    trig = triggers if triggers is not None else triggers_from_config(config)
    rel_pos = state.intr_pos - state.ego_pos[:, None, :]
    rel_vel = state.intr_vel - state.ego_vel[:, None, :]
    dist = np.sqrt(np.einsum("bmk,bmk->bm", rel_pos, rel_pos))
    ctx = TriggerContext(rel_pos, rel_vel, dist, state.intr_type, state.active)
    fired = trig[0](ctx)
    for t in trig[1:]:
        fired = fired | t(ctx)
    kind = state.intr_type
    p_pos, p_vel, p_kind, p_dist, p_fired = plane_bodies(state, config.sensing_radius)
    if p_kind.shape[1]:  # the planes join the intruders, sorted with them by distance
        rel_pos = np.concatenate([rel_pos, p_pos], axis=1)
        rel_vel = np.concatenate([rel_vel, p_vel], axis=1)
        kind = np.concatenate([kind, p_kind], axis=1)
        dist = np.concatenate([dist, p_dist], axis=1)
        fired = np.concatenate([fired, p_fired], axis=1)
    goal_delta = state.goal - state.ego_pos
    B, M = fired.shape
    K = int(fired.sum(axis=1).max()) if M else 0
    if K == 0:
        return Observation(np.zeros((B, 0, EVENT_DIM)), np.zeros((B, 0), dtype=bool),
                           state.ego_vel.copy(), goal_delta)
    order = np.argsort(np.where(fired, dist, np.inf), axis=1, kind="stable")[:, :K]
    mask = np.take_along_axis(fired, order, axis=1)
    events = np.empty((B, K, EVENT_DIM))
    events[..., TYPE] = np.take_along_axis(kind, order, axis=1)
    events[..., REL_POS] = np.take_along_axis(rel_pos, order[..., None], axis=1)
    events[..., REL_VEL] = np.take_along_axis(rel_vel, order[..., None], axis=1)
    events[..., EGO_VEL] = state.ego_vel[:, None, :]
    events[..., GOAL] = goal_delta[:, None, :]
    events *= mask[..., None]
    return Observation(events, mask, state.ego_vel.copy(), goal_delta)


def fixed_width(obs: Observation, n: int, goal_range: float | None = None) -> np.ndarray:
    """The nearest ``n`` events, zero-padded, flattened with their mask and the ego terms.

    ``goal_range`` (m), if given, shortens every goal offset to at most that length (direction
    kept), so a policy never sees a goal distance outside what it was trained on.

    Returns:
        [B, n·13 + n + 6] float32: events, mask (0/1), ego velocity, goal delta. The layout
        RL and BC baselines consume.
    """
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise InputError(f"n: expected an integer >= 1, got {n!r}")
    B, K = obs.mask.shape
    dist = np.where(obs.mask, np.linalg.norm(obs.events[..., REL_POS], axis=-1), np.inf)
    order = np.argsort(dist, axis=1, kind="stable")[:, :n]
    ev = np.zeros((B, n, EVENT_DIM))
    mk = np.zeros((B, n))
    take = min(n, K)
    if take:
        ev[:, :take] = np.take_along_axis(obs.events, order[..., None], axis=1)
        mk[:, :take] = np.take_along_axis(obs.mask, order, axis=1)
    goal = obs.goal_delta
    if goal_range is not None:
        scale = np.minimum(1.0, goal_range / np.maximum(np.linalg.norm(goal, axis=1), 1e-9))[:, None]
        goal = goal * scale
        ev[..., GOAL] = goal[:, None, :]
    ev *= mk[..., None]
    return np.concatenate([ev.reshape(B, -1), mk, obs.ego_velocity, goal], axis=1).astype(np.float32)


def fixed_width_size(n: int) -> int:
    """Width of :func:`fixed_width`'s output for ``n`` events."""
    return n * EVENT_DIM + n + 6
