"""The arrays of a batch of worlds, and the pure functions on them: the live state a World steps,
the privileged snapshot a planner may be handed (:class:`Truth`), the outcome classification and
the sphere distances."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from era.codes import COLLISION, SAFE, WARNING
from era.errors import InputError
from era.world.config import WorldConfig


@dataclass
class Manoeuvres:
    """Intruders that turn and change speed ([B,M] each): piecewise-constant segments of a yaw rate
    of the velocity and a rate of change of speed, the next segment drawn in advance so that a
    privileged planner can predict the motion exactly (:func:`steer`). Only slots with ``on`` move so."""

    on: np.ndarray  # bool
    turn_rate: np.ndarray  # rad/s, yaw rate of the velocity in the current segment
    accel: np.ndarray  # m/s², rate of change of speed in the current segment
    steps_left: np.ndarray  # int64, steps left in the current segment
    next_turn_rate: np.ndarray  # rad/s, the next segment's
    next_accel: np.ndarray  # m/s²
    next_steps: np.ndarray  # int64, the next segment's length (0: not drawn yet)
    speed_lo: np.ndarray  # m/s, the speed is held in [speed_lo, speed_hi]
    speed_hi: np.ndarray

    @classmethod
    def empty(cls, batch_size: int, slots: int) -> Manoeuvres:
        z, zi = np.zeros((batch_size, slots)), np.zeros((batch_size, slots), np.int64)
        return cls(np.zeros((batch_size, slots), bool), z.copy(), z.copy(), zi.copy(), z.copy(), z.copy(), zi.copy(),
                   z.copy(), z.copy())

    def copy(self) -> Manoeuvres:
        return Manoeuvres(*(getattr(self, f).copy() for f in self.__dataclass_fields__))

    def take(self, rows: np.ndarray) -> Manoeuvres:
        """The environments ``rows``."""
        return Manoeuvres(*(getattr(self, f)[rows] for f in self.__dataclass_fields__))


def steer(m: Manoeuvres, vel: np.ndarray, dt: float) -> None:
    """One step of the manoeuvring slots' velocity ``vel`` [B,M,3], in place: a segment whose steps
    are used up gives way to the next one (or, with none drawn, to flying straight on), then the
    velocity turns by ``turn_rate·dt`` about the vertical and its speed moves by ``accel·dt``, held in
    ``[speed_lo, speed_hi]`` (so each step turns by at most the segment's rate and changes speed by at
    most its acceleration)."""
    on = m.on
    if not on.any():
        return
    ended = on & (m.steps_left <= 0)
    if ended.any():
        switch = ended & (m.next_steps > 0)
        straight = ended & ~switch
        m.turn_rate[switch], m.accel[switch] = m.next_turn_rate[switch], m.next_accel[switch]
        m.steps_left[switch], m.next_steps[switch] = m.next_steps[switch], 0
        m.turn_rate[straight], m.accel[straight] = 0.0, 0.0
    yaw = m.turn_rate * dt
    c, s = np.cos(yaw), np.sin(yaw)
    vx, vy, vz = vel[..., 0], vel[..., 1], vel[..., 2]
    turned = np.stack([c * vx - s * vy, s * vx + c * vy, vz], axis=-1)
    speed = np.sqrt(np.einsum("bmk,bmk->bm", turned, turned))
    target = np.clip(speed + m.accel * dt, m.speed_lo, m.speed_hi)
    turned *= (target / np.maximum(speed, 1e-12))[..., None]
    vel[on] = turned[on]
    m.steps_left[on] -= 1


@dataclass
class Pursuit:
    """Intruders that chase the ego ([B,M] each): each step the velocity turns toward the ego's
    position by at most ``turn_rate·dt`` at a constant ``speed`` (:func:`pursue`)."""

    on: np.ndarray  # bool
    turn_rate: np.ndarray  # rad/s, the largest turn of the velocity's direction
    speed: np.ndarray  # m/s

    @classmethod
    def empty(cls, batch_size: int, slots: int) -> Pursuit:
        z = np.zeros((batch_size, slots))
        return cls(np.zeros((batch_size, slots), bool), z.copy(), z.copy())

    def copy(self) -> Pursuit:
        return Pursuit(self.on.copy(), self.turn_rate.copy(), self.speed.copy())


def pursue(turn_rate: np.ndarray, speed: np.ndarray, vel: np.ndarray, pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Velocities [...,3] turned toward ``target - pos`` by at most ``turn_rate`` (rad per step here,
    [...]) in the plane they span, at ``speed``: a pure pursuit with a turn-rate limit."""
    los = target - pos
    u = los / np.maximum(np.sqrt(np.einsum("...k,...k->...", los, los)), 1e-12)[..., None]
    v = vel / np.maximum(np.sqrt(np.einsum("...k,...k->...", vel, vel)), 1e-12)[..., None]
    cos = np.clip(np.einsum("...k,...k->...", v, u), -1.0, 1.0)
    angle = np.arccos(cos)
    perp = u - cos[..., None] * v
    n = np.sqrt(np.einsum("...k,...k->...", perp, perp))
    side = np.stack([-v[..., 1], v[..., 0], np.zeros_like(cos)], axis=-1)  # head-on: turn to a side
    perp = np.where((n > 1e-9)[..., None], perp / np.maximum(n, 1e-12)[..., None], side)
    step = np.minimum(angle, turn_rate)
    out = np.cos(step)[..., None] * v + np.sin(step)[..., None] * perp
    out = np.where((angle <= turn_rate)[..., None], u, out)
    return out * speed[..., None]


def keep_in_band(pos: np.ndarray, vels: tuple[np.ndarray, ...], active: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray) -> None:
    """Hold every active body whose centre altitude ``pos[..., 2]`` left ``[lo, hi]`` at that bound, in
    place, with the vertical velocity toward the plane removed from each of ``vels`` (it slides along it)."""
    z = pos[..., 2]
    low = active & (z < lo)
    high = active & (z > hi)
    if low.any():
        z[low] = lo[low]
        for v in vels:
            v[..., 2][low] = np.maximum(v[..., 2][low], 0.0)
    if high.any():
        z[high] = hi[high]
        for v in vels:
            v[..., 2][high] = np.minimum(v[..., 2][high], 0.0)


@dataclass
class WorldState:
    """All arrays of a batch of B environments with M intruder slots (float64, SI units)."""

    ego_pos: np.ndarray  # [B,3]
    ego_vel: np.ndarray  # [B,3]
    start: np.ndarray  # [B,3]
    goal: np.ndarray  # [B,3]
    time: np.ndarray  # [B] seconds since reset
    steps: np.ndarray  # [B] steps since reset
    reached: np.ndarray  # [B] bool, sticky once the goal is reached
    intr_pos: np.ndarray  # [B,M,3]
    intr_vel: np.ndarray  # [B,M,3] current velocity
    intr_base_vel: np.ndarray  # [B,M,3]
    intr_lat: np.ndarray  # [B,M,3] unit direction of a bird's oscillation
    intr_amp: np.ndarray  # [B,M] oscillation amplitude (m)
    intr_omega: np.ndarray  # [B,M] oscillation angular frequency (rad/s)
    intr_phase: np.ndarray  # [B,M] oscillation phase at spawn
    intr_sin: np.ndarray  # [B,M] sin of the current oscillation phase
    intr_cos: np.ndarray  # [B,M] cos of the current oscillation phase
    intr_sin_dt: np.ndarray  # [B,M] sin(omega·dt): the per-step phase rotation
    intr_cos_dt: np.ndarray  # [B,M] cos(omega·dt)
    intr_age: np.ndarray  # [B,M] seconds since spawn
    intr_type: np.ndarray  # [B,M] int8 type code
    intr_radius: np.ndarray  # [B,M]
    active: np.ndarray  # [B,M] bool
    pinned: np.ndarray  # [B,M] bool: placed by a scenario, never recycled by a spawner
    intr_mode: np.ndarray  # [B,M] int8 encounter mode that spawned it (-1: none)
    intr_ttc: np.ndarray  # [B,M] intended time to closest approach at spawn (s; nan: none)
    intr_clearance: np.ndarray  # [B,M] intended surface clearance at spawn (m; nan: none)
    any_oscillation: bool = False  # some slot has ever held an oscillating intruder
    manoeuvre: Manoeuvres | None = None  # slots that turn and change speed (None: none ever did)
    pursuit: Pursuit | None = None  # slots that chase the ego (None: none ever did)
    ground: bool = False  # the plane z = 0 is a body (from WorldConfig.ground)
    ceiling: float | None = None  # altitude of a ceiling plane (m); None: none

    @property
    def batch_size(self) -> int:
        return self.ego_pos.shape[0]


@dataclass(frozen=True)
class Truth:
    """A privileged snapshot of B environments: every body's true state and motion model.

    Only a privileged planner (the ``oracle``) is handed this, by the episode runner, before each
    decision. Plain copies of the world's arrays (float64, SI units), so the planner never needs
    the world itself. An intruder moves as ``p(t) = p + base_vel·t + amp·(sin(φ + ω t) − sin φ)·lat``
    with ``sin φ = osc_sin``, ``cos φ = osc_cos`` (drones and statics: ``amp = 0``), its altitude
    clipped to ``[intr_z_min, intr_z_max]`` (the world holds intruders off the ground and a ceiling);
    a manoeuvring one (``manoeuvre.on``) is stepped instead, as the world steps it (:func:`steer`),
    and a pursuer (``pursuit.on``) turns toward the ego after every step (:func:`pursue`).
    """

    ego_pos: np.ndarray  # [B,3]
    ego_vel: np.ndarray  # [B,3]
    goal: np.ndarray  # [B,3]
    time: np.ndarray  # [B] seconds since reset
    intr_pos: np.ndarray  # [B,M,3]
    intr_base_vel: np.ndarray  # [B,M,3]
    intr_vel: np.ndarray  # [B,M,3] current velocity (base plus oscillation)
    intr_lat: np.ndarray  # [B,M,3] unit direction of the oscillation
    intr_amp: np.ndarray  # [B,M] oscillation amplitude (m)
    intr_omega: np.ndarray  # [B,M] oscillation angular frequency (rad/s)
    osc_sin: np.ndarray  # [B,M] sin of the current oscillation phase
    osc_cos: np.ndarray  # [B,M] cos of the current oscillation phase
    oscillating: bool  # false: the world steps every intruder at its base velocity
    intr_type: np.ndarray  # [B,M] int8 type code
    intr_radius: np.ndarray  # [B,M] (m)
    active: np.ndarray  # [B,M] bool
    intr_z_min: np.ndarray  # [B,M] lowest centre altitude the intruder is held at (m; -inf: none)
    intr_z_max: np.ndarray  # [B,M] highest centre altitude (m; inf: none)
    ego_radius: float
    v_max: float
    a_max: float
    dt: float
    warning_distance: float
    ground: bool  # the plane z = 0 is a body
    ceiling: float | None  # altitude of a ceiling plane (m), None: none
    manoeuvre: Manoeuvres | None = None  # slots that turn and change speed (:func:`steer`); None: none
    pursuit: Pursuit | None = None  # slots that chase the ego (:func:`pursue`); None: none

    @property
    def batch_size(self) -> int:
        return self.ego_pos.shape[0]

    @classmethod
    def snapshot(cls, cfg: WorldConfig, s: WorldState, lo: np.ndarray, hi: np.ndarray) -> Truth:
        """Copies of ``s``'s arrays with the world's parameters; ``lo`` / ``hi``: every slot's altitude band."""
        lo, hi = np.broadcast_arrays(lo, hi)
        return cls(
            ego_pos=s.ego_pos.copy(), ego_vel=s.ego_vel.copy(), goal=s.goal.copy(), time=s.time.copy(),
            intr_pos=s.intr_pos.copy(), intr_base_vel=s.intr_base_vel.copy(), intr_vel=s.intr_vel.copy(),
            intr_lat=s.intr_lat.copy(), intr_amp=s.intr_amp.copy(), intr_omega=s.intr_omega.copy(),
            osc_sin=s.intr_sin.copy(), osc_cos=s.intr_cos.copy(), oscillating=bool(s.any_oscillation),
            intr_type=s.intr_type.copy(), intr_radius=s.intr_radius.copy(), active=s.active.copy(),
            intr_z_min=lo.copy(), intr_z_max=hi.copy(), ego_radius=float(cfg.ego_radius), v_max=float(cfg.v_max),
            a_max=float(cfg.a_max), dt=float(cfg.dt), warning_distance=float(cfg.warning_distance),
            ground=bool(cfg.ground), ceiling=None if cfg.ceiling is None else float(cfg.ceiling),
            manoeuvre=None if s.manoeuvre is None or not s.manoeuvre.on.any() else s.manoeuvre.copy(),
            pursuit=None if s.pursuit is None or not s.pursuit.on.any() else s.pursuit.copy(),
        )


def classify(min_surface_distance: np.ndarray, warning_distance: float) -> np.ndarray:
    """Per-step outcome: collision if surfaces overlap, warning if closer than the line, else safe."""
    d = np.asarray(min_surface_distance)
    return np.where(d < 0.0, COLLISION, np.where(d < warning_distance, WARNING, SAFE)).astype(np.int8)


def surface_distances(ego_pos: np.ndarray, ego_radius: float, intr_pos: np.ndarray,
                      intr_radius: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Exact sphere-sphere surface distances ``‖p_e − p_i‖ − r_e − r_i`` [B,M]; inf where inactive."""
    diff = intr_pos - ego_pos[:, None, :]
    d = np.sqrt(np.einsum("bmk,bmk->bm", diff, diff)) - ego_radius - intr_radius
    return np.where(active, d, np.inf)


def check_finite(name: str, array: np.ndarray, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Refuse arrays of the wrong shape or with NaN/inf, naming the field and the first bad index."""
    a = np.asarray(array, dtype=np.float64)
    if shape is not None and a.shape != shape:
        raise InputError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise InputError(f"{name}: non-finite value {a[tuple(bad)]!r} at index {tuple(int(i) for i in bad)}")
    return a
