"""Tracks of the event list's intruders, step to step: what a forecast can know beyond one list.

A tracker is composed of small parts, each a function on arrays: :func:`predict` (constant velocity,
white-acceleration process noise), :func:`gated_pairs` (global nearest neighbour inside a gate, one
environment at a time with ``scipy.optimize.linear_sum_assignment``, same type only), :func:`update`
(a Kalman filter that measures position and velocity), and the life rules of :class:`Tracker`
(a track starts on first sight, must be seen ``confirm_hits`` times before it may coast, coasts
``coast_steps`` missed steps with a growing uncertainty radius, and is deleted then).

The frame is the ego's own, dead-reckoned: its origin is where the ego was at :meth:`Tracker.reset`,
advanced by the listed ego velocity times ``dt`` every step (the world moves the ego by its new
velocity). A body is at ``e + Δp`` in it and moves at ``Δv + v_ego``; the frame's drift cancels,
since a forecast needs positions relative to the ego only. Nothing here reads the world's truth:
the tracker sees the observations it is given, nothing else.

The ground is remembered too: the event list drops it once the ego is higher than the sensing
radius, and a forecast of the list alone then puts it right at that radius, below a UAV that has
climbed over traffic (a lower goal looks underground). The tracker lists it where it was last seen,
dead-reckoned, and far below, out of any forecast's reach, before it was ever seen.

Each track keeps one 2×2 covariance of (position, velocity) shared by the three axes: the process
and measurement noises are isotropic, so the axes are three copies of the same filter.

:meth:`Tracker.step_numpy` composes those parts on arrays and is the definition; :meth:`Tracker.step`,
the one the controllers call, is its compiled pass (:mod:`era.forecast.tracker_kernels`: one kernel per
step, every row, slot and detection, the ambiguous associations included), equal to it bit for bit.
Both sum in a fixed order, no ``einsum``, norm or BLAS product whose order NumPy or OpenBLAS picks by
CPU, so the tracks are the same on every dispatch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from era.codes import GROUND, MAX_MAGNITUDE
from era.forecast import tracker_kernels as kernels
from era.forecast.config import TrackerConfig
from era.world.events import EGO_VEL, GOAL, REL_POS, REL_VEL, TYPE, Observation, make_observation

#: How far below the ego a ground never seen is listed (m): below anything a forecast can reach.
UNSEEN_GROUND = 1000.0


@dataclass(frozen=True)
class TrackedList:
    """The tracker's view of one step: a filtered event list in the observation's format.

    Every detected intruder appears at its track's filtered state, a confirmed track that was not
    detected at its coasted one; listed planes (ground, ceiling) pass through as listed, and an unlisted
    ground is added where it is remembered (``TrackerConfig.remember_ground``).
    """

    observation: Observation
    uncertainty: np.ndarray  # [B,K] radius (m) the forecast subtracts from each row's clearance (0: planes, seen tracks)
    track: np.ndarray  # [B,K] each row's track slot (-1: a plane, or a detection no slot was left for)
    coasting: np.ndarray  # [B,K] the row is a track not detected this step


@dataclass(frozen=True)
class Tracks:
    """A copy of the tracker's state (``[B,T]`` slots): for traces, replays and tests."""

    alive: np.ndarray  # [B,T]
    kind: np.ndarray  # [B,T] type code
    position: np.ndarray  # [B,T,3] relative to the ego now (m)
    velocity: np.ndarray  # [B,T,3] absolute (m/s)
    covariance: np.ndarray  # [B,T,2,2] of (position, velocity) along each axis
    hits: np.ndarray  # [B,T] detections so far
    misses: np.ndarray  # [B,T] missed steps since the last detection
    age: np.ndarray  # [B,T] steps since the track started


def _norm2(v: np.ndarray) -> np.ndarray:
    """The squared norm of 3-vectors [...,3], summed ``(x² + y²) + z²`` (the kernels' order)."""
    return v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2]


def _mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Stacked products of 2×2 matrices [...,2,2] and 2×m ones [...,2,m], each entry
    ``a[i,0]·b[0,j] + a[i,1]·b[1,j]`` (not ``@``: OpenBLAS's kernel, picked by CPU, fuses and orders them)."""
    return a[..., :, 0, None] * b[..., None, 0, :] + a[..., :, 1, None] * b[..., None, 1, :]


def predict(position: np.ndarray, velocity: np.ndarray, cov: np.ndarray, dt: float, accel_noise: float
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One constant-velocity step of ``dt``: states [...,3] and covariances [...,2,2] (white acceleration of std
    ``accel_noise``: ``Q = q²·[[dt⁴/4, dt³/2], [dt³/2, dt²]]``)."""
    q = accel_noise ** 2
    p00, p01, p11 = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    out = np.empty_like(cov)
    out[..., 0, 0] = p00 + 2.0 * dt * p01 + dt * dt * p11 + q * dt ** 4 / 4.0
    out[..., 0, 1] = out[..., 1, 0] = p01 + dt * p11 + q * dt ** 3 / 2.0
    out[..., 1, 1] = p11 + q * dt * dt
    return position + velocity * dt, velocity.copy(), out


def update(position: np.ndarray, velocity: np.ndarray, cov: np.ndarray, z_pos: np.ndarray, z_vel: np.ndarray,
           r_pos: np.ndarray, r_vel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Kalman update of states [n,3] and covariances [n,2,2] with measured positions and velocities [n,3]
    of noise std ``r_pos``, ``r_vel`` [n] (``H = I``; Joseph form, so the covariance stays symmetric)."""
    s = cov.copy()
    s[:, 0, 0] += r_pos ** 2
    s[:, 1, 1] += r_vel ** 2
    det = s[:, 0, 0] * s[:, 1, 1] - s[:, 0, 1] * s[:, 1, 0]
    s_inv = np.empty_like(s)
    s_inv[:, 0, 0], s_inv[:, 1, 1] = s[:, 1, 1] / det, s[:, 0, 0] / det
    s_inv[:, 0, 1], s_inv[:, 1, 0] = -s[:, 0, 1] / det, -s[:, 1, 0] / det
    gain = _mm(cov, s_inv)  # [n,2,2]
    innovation = np.stack([z_pos - position, z_vel - velocity], axis=1)  # [n,2,3]
    state = np.stack([position, velocity], axis=1) + _mm(gain, innovation)
    i_kh = np.eye(2) - gain
    r = np.zeros_like(cov)
    r[:, 0, 0], r[:, 1, 1] = r_pos ** 2, r_vel ** 2
    new_cov = _mm(_mm(i_kh, cov), i_kh.transpose(0, 2, 1)) + _mm(_mm(gain, r), gain.transpose(0, 2, 1))
    return state[:, 0], state[:, 1], new_cov


def gated_pairs(cost: np.ndarray, allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Global nearest neighbour: the (row, track, detection) triples that minimise the summed ``cost``
    [B,T,D] over the ``allowed`` pairs, each track and detection used at most once per row.

    A row where every track and detection has at most one allowed partner is assigned as it is
    (no solver); only rows with a choice to make call ``linear_sum_assignment``.
    """
    from scipy.optimize import linear_sum_assignment

    per_track, per_det = allowed.sum(axis=2), allowed.sum(axis=1)
    ambiguous = (per_track > 1).any(axis=1) | (per_det > 1).any(axis=1)
    plain = allowed & ~ambiguous[:, None, None]
    rows, tracks, dets = (list(a) for a in np.nonzero(plain))
    for b in np.flatnonzero(ambiguous):
        ti, di = np.flatnonzero(per_track[b]), np.flatnonzero(per_det[b])
        sub = np.where(allowed[b][np.ix_(ti, di)], cost[b][np.ix_(ti, di)], np.inf)
        big = np.nanmax(np.where(np.isfinite(sub), sub, np.nan)) * 2.0 + 1.0
        r, c = linear_sum_assignment(np.where(np.isfinite(sub), sub, big))
        keep = np.isfinite(sub[r, c])
        rows += [b] * int(keep.sum())
        tracks += list(ti[r[keep]])
        dets += list(di[c[keep]])
    return np.asarray(rows, np.intp), np.asarray(tracks, np.intp), np.asarray(dets, np.intp)


def kernel_terms(config: TrackerConfig, dt: float) -> np.ndarray:
    """The scalars of :func:`era.forecast.tracker_kernels.tracker_step`, in its order, each made as
    :func:`predict` and :meth:`Tracker.step_numpy` make it (``2·dt``, ``q·dt⁴/4``, ``latency·dt`` ...)."""
    q = config.acceleration_noise ** 2
    terms = np.empty(kernels.N_TERMS)
    terms[kernels.DT], terms[kernels.LATENCY_DT] = dt, config.latency * dt
    terms[kernels.PREDICT_P01], terms[kernels.PREDICT_P11] = 2.0 * dt, dt * dt
    terms[kernels.Q00], terms[kernels.Q01], terms[kernels.Q11] = q * dt ** 4 / 4.0, q * dt ** 3 / 2.0, q * dt * dt
    terms[kernels.POSITION_NOISE], terms[kernels.POSITION_NOISE_PER_M] = config.position_noise, config.position_noise_per_m
    terms[kernels.VELOCITY_NOISE], terms[kernels.VELOCITY_NOISE_PER_M] = config.velocity_noise, config.velocity_noise_per_m
    terms[kernels.GATE], terms[kernels.GATE_SIGMAS] = config.gate, config.gate_sigmas
    terms[kernels.RADIUS_GROWTH], terms[kernels.UNSEEN_DEPTH] = config.radius_growth, UNSEEN_GROUND
    terms[kernels.MAX_MAGNITUDE] = MAX_MAGNITUDE
    return terms


class Tracker:
    """Tracks for a batch of environments (per-row state, reset per episode).

    The state's arrays (``alive``, ``kind``, ``position``, ``velocity``, ``cov``, ``hits``, ``misses``,
    ``age``, ``ground``, ``ego``: ``[B,T,...]`` slots) are made at :meth:`reset` and updated in place by
    :meth:`step`: copy what is kept from one step to the next (:meth:`tracks` does).

    Args:
        config: gate, life rules, noises and the sensor's latency.
        dt: the world's step (s).
    """

    def __init__(self, config: TrackerConfig | None = None, dt: float = 0.05):
        self.config = config or TrackerConfig()
        self.dt = float(dt)
        # compile (or load) the step's kernel now, on an empty list: the first step in flight must not pay for it
        self.reset(1)
        self.step(Observation(np.zeros((1, 0, 13)), np.zeros((1, 0), bool), np.zeros((1, 3)), np.zeros((1, 3))))
        self.reset(1)

    def reset(self, batch_size: int = 1) -> None:
        """Forget every track: a new episode in each of ``batch_size`` environments."""
        B, T = int(batch_size), self.config.max_tracks
        self.ego = np.zeros((B, 3))
        self.alive = np.zeros((B, T), bool)
        self.kind = np.zeros((B, T), np.int8)
        self.position = np.zeros((B, T, 3))  # in the dead-reckoned frame
        self.velocity = np.zeros((B, T, 3))
        self.cov = np.zeros((B, T, 2, 2))
        self.hits = np.zeros((B, T), np.int64)
        self.misses = np.zeros((B, T), np.int64)
        self.age = np.zeros((B, T), np.int64)
        self.ground = np.full(B, np.nan)  # the ground's altitude in the frame (nan: never listed)
        self._started = False
        self._terms = kernel_terms(self.config, self.dt)

    @property
    def batch_size(self) -> int:
        return self.alive.shape[0]

    def tracks(self) -> Tracks:
        """The state now, positions relative to the ego."""
        rel = np.where(self.alive[..., None], self.position - self.ego[:, None, :], 0.0)
        return Tracks(self.alive.copy(), self.kind.copy(), rel, self.velocity.copy(), self.cov.copy(),
                      self.hits.copy(), self.misses.copy(), self.age.copy())

    def step(self, obs: Observation) -> TrackedList:
        """Take one step's (validated) observation; returns the filtered event list: :meth:`step_numpy`'s
        numbers, bit for bit, in one compiled pass (:func:`era.forecast.tracker_kernels.tracker_step`)."""
        cfg = self.config
        if obs.batch_size != self.batch_size:
            self.reset(obs.batch_size)
        ev, mask = np.ascontiguousarray(obs.events, np.float64), np.ascontiguousarray(obs.mask, np.bool_)
        ego_vel, goal = np.ascontiguousarray(obs.ego_velocity, np.float64), np.ascontiguousarray(obs.goal_delta, np.float64)
        events, kept, radius, track, coasting, ok = kernels.tracker_step(
            ev, mask, ego_vel, goal, self.ego, self.alive, self.kind, self.position, self.velocity, self.cov, self.hits,
            self.misses, self.age, self.ground, self._terms, cfg.confirm_hits, cfg.coast_steps, self._started,
            cfg.remember_ground)
        self._started = True
        # the list is valid by construction (zero padding, legal codes) once its values are in bounds
        out = Observation(events, kept, ego_vel, goal) if ok else make_observation(events, kept, ego_vel, goal)
        return TrackedList(out, radius, track, coasting)

    def step_numpy(self, obs: Observation) -> TrackedList:
        """:meth:`step` on arrays, part by part (:func:`predict`, :func:`gated_pairs`, :func:`update`): the
        definition the compiled step is held to."""
        cfg, dt = self.config, self.dt
        if obs.batch_size != self.batch_size:
            self.reset(obs.batch_size)
        if self._started:
            self.ego = self.ego + obs.ego_velocity * dt
            self.position, self.velocity, self.cov = predict(self.position, self.velocity, self.cov, dt,
                                                             cfg.acceleration_noise)
        self._started = True
        self.age += self.alive
        ev, mask = obs.events, obs.mask
        is_body = mask & (ev[..., TYPE] < GROUND)
        ground_row = mask & (ev[..., TYPE] == GROUND)
        listed = ground_row.any(axis=1)
        # the ground event is the plane's point below the ego: Δp = (0, 0, −z); remember where it is
        self.ground = np.where(listed, self.ego[:, 2] + np.where(ground_row, ev[..., 3], 0.0).sum(axis=1), self.ground)
        rng = np.sqrt(_norm2(ev[..., REL_POS]))
        z_vel = ev[..., REL_VEL] + obs.ego_velocity[:, None, :]
        z_pos = self.ego[:, None, :] + ev[..., REL_POS] + z_vel * (cfg.latency * dt)  # advanced by the latency
        r_pos = cfg.position_noise + cfg.position_noise_per_m * rng
        r_vel = cfg.velocity_noise + cfg.velocity_noise_per_m * rng
        # associate: same type, inside the gate (which widens with the predicted and measured spread)
        d2 = _norm2(self.position[:, :, None, :] - z_pos[:, None, :, :])
        spread = np.sqrt(self.cov[:, :, None, 0, 0] + r_pos[:, None, :] ** 2)
        gate = np.maximum(cfg.gate, cfg.gate_sigmas * spread)
        allowed = (self.alive[:, :, None] & is_body[:, None, :] & (d2 <= gate * gate)
                   & (self.kind[:, :, None] == ev[:, None, :, TYPE].astype(np.int8)))
        b, t, d = gated_pairs(d2, allowed)
        seen = np.zeros_like(self.alive)
        seen[b, t] = True
        if len(b):
            p, v, c = update(self.position[b, t], self.velocity[b, t], self.cov[b, t], z_pos[b, d], z_vel[b, d],
                             r_pos[b, d], r_vel[b, d])
            self.position[b, t], self.velocity[b, t], self.cov[b, t] = p, v, c
        self.hits += seen
        self.misses = np.where(seen, 0, self.misses + self.alive)
        # delete: a tentative track that missed (a phantom), a confirmed one that coasted too long
        confirmed = self.hits >= cfg.confirm_hits
        self.alive &= seen | (confirmed & (self.misses <= cfg.coast_steps))
        # start a track on every detection no track took, in the row's free slots
        taken = np.zeros_like(is_body)
        taken[b, d] = True
        fresh = is_body & ~taken
        row_of = np.full(mask.shape, -1, np.intp)  # each event row's track slot
        row_of[b, d] = t
        for r in np.flatnonzero(fresh.any(axis=1)):
            dets, free = np.flatnonzero(fresh[r]), np.flatnonzero(~self.alive[r])[: int(fresh[r].sum())]
            dets = dets[: len(free)]
            self.alive[r, free], self.kind[r, free] = True, ev[r, dets, TYPE].astype(np.int8)
            self.position[r, free], self.velocity[r, free] = z_pos[r, dets], z_vel[r, dets]
            self.cov[r, free] = 0.0
            self.cov[r, free, 0, 0], self.cov[r, free, 1, 1] = r_pos[r, dets] ** 2, r_vel[r, dets] ** 2
            self.hits[r, free], self.misses[r, free], self.age[r, free] = 1, 0, 0
            row_of[r, dets] = free
        return self._listed(obs, row_of, fresh & (row_of < 0))

    def _listed(self, obs: Observation, row_of: np.ndarray, untracked: np.ndarray) -> TrackedList:
        """The filtered event list: live tracks, detections no slot took (as listed), planes as listed."""
        ev, mask = obs.events, obs.mask
        B, T = self.alive.shape
        planes = mask & (ev[..., TYPE] >= GROUND)
        keep_raw = planes | untracked
        if self.config.remember_ground:  # an unlisted ground: where it was last seen, or out of reach
            unlisted = ~(planes & (ev[..., TYPE] == GROUND)).any(axis=1)
            depth = np.where(np.isnan(self.ground), UNSEEN_GROUND, self.ego[:, 2] - self.ground)
            ground = np.zeros((B, 1, ev.shape[-1]))
            ground[:, 0, TYPE], ground[:, 0, 3] = GROUND, -depth
            ground[:, 0, REL_VEL], ground[:, 0, EGO_VEL] = -obs.ego_velocity, obs.ego_velocity
            ground[:, 0, GOAL] = obs.goal_delta
            ev = np.concatenate([ev, ground], axis=1)
            keep_raw = np.concatenate([keep_raw, unlisted[:, None]], axis=1)
            planes = np.concatenate([planes, unlisted[:, None]], axis=1)
            mask = np.concatenate([mask, unlisted[:, None]], axis=1)
        rel_p = self.position - self.ego[:, None, :]
        track_rows = np.zeros((B, T, ev.shape[-1]))
        track_rows[..., TYPE] = self.kind
        track_rows[..., REL_POS] = rel_p
        track_rows[..., REL_VEL] = self.velocity - obs.ego_velocity[:, None, :]
        track_rows[..., EGO_VEL] = obs.ego_velocity[:, None, :]
        track_rows[..., GOAL] = obs.goal_delta[:, None, :]
        rows = np.concatenate([track_rows, ev], axis=1)
        valid = np.concatenate([self.alive, keep_raw], axis=1)
        slot = np.concatenate([np.broadcast_to(np.arange(T), (B, T)), np.full(mask.shape, -1)], axis=1)
        radius = np.concatenate([self.misses * self.config.radius_growth, np.zeros(mask.shape)], axis=1)
        coast = np.concatenate([self.alive & (self.misses > 0), np.zeros(mask.shape, bool)], axis=1)
        dist = np.where(rows[..., TYPE] >= GROUND, np.abs(rows[..., 3]), np.sqrt(_norm2(rows[..., REL_POS])))
        order = np.argsort(np.where(valid, dist, np.inf), axis=1, kind="stable")
        K = int(valid.sum(axis=1).max(initial=0))
        order = order[:, :K]
        take = lambda a: np.take_along_axis(a, order[..., None] if a.ndim == 3 else order, axis=1)  # noqa: E731
        kept = take(valid)
        events = np.where(kept[..., None], take(rows), 0.0)
        out = make_observation(events, kept, obs.ego_velocity, obs.goal_delta)
        return TrackedList(out, np.where(kept, take(radius), 0.0), np.where(kept, take(slot), -1), kept & take(coast))


__all__ = ["TrackedList", "Tracker", "Tracks", "gated_pairs", "kernel_terms", "predict", "update"]
