"""The vectorised sphere world: B environments stepped as arrays.

Bodies are spheres. The ego tracks its commanded velocity under an acceleration limit;
drones fly at constant velocity (or manoeuvre: turn and change speed in segments,
:func:`era.world.state.steer`), birds add a sinusoidal lateral oscillation to a base velocity,
static obstacles stay put. No Python loop runs over environments or bodies.

The ground, the plane z = 0 (``WorldConfig.ground``), and an optional ceiling plane are bodies
too: a step with the ego's surface through one is a collision, within the warning distance of
one a warning (``StepOutcome.min_surface_distance`` is the min over intruders and planes). The
physics stays simple: the planes do not stop the ego (it may fly through; every such step is a
collision). Intruders keep out of them: drones and birds keep their centre at least
``intruder_floor`` above the ground (and below a ceiling), held there with the vertical velocity
toward the plane removed when their motion would take them across; statics stand on the ground.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from era.errors import InputError
from era.world.actions import speed_clip
from era.world.config import WorldConfig
from era.world.geometry import cross, unit
from era.world.quadrotor import Quadrotor
from era.world.state import (
    Manoeuvres,
    Pursuit,
    Truth,
    WorldState,
    check_finite,
    classify,
    keep_in_band,
    pursue,
    steer,
    surface_distances,
)


class Spawner(Protocol):
    """Keeps a world's intruders alive: called after every reset and every step."""

    def reset(self, world: "World", rng: np.random.Generator) -> None: ...

    def update(self, world: "World", rng: np.random.Generator) -> None: ...


@dataclass(frozen=True)
class FixedIntruders:
    """Intruders a scenario places at reset, in every environment; spawners never recycle them."""

    position: np.ndarray  # [n,3]
    velocity: np.ndarray  # [n,3] base velocity
    kind: np.ndarray  # [n] type codes
    amplitude: np.ndarray  # [n] bird oscillation amplitude (m)
    frequency: np.ndarray  # [n] bird oscillation frequency (Hz)
    behaviour: np.ndarray | None = None  # [n] int8 BEHAVIOURS code (None: every one flies straight)
    turn_at: np.ndarray | None = None  # [n] manoeuvre: steps flown straight before the turn
    turn_rate: np.ndarray | None = None  # [n] manoeuvre: yaw rate of the turn (rad/s); pursuit: its largest turn
    accel: np.ndarray | None = None  # [n] manoeuvre: rate of change of speed during the turn (m/s²)
    turn_steps: np.ndarray | None = None  # [n] manoeuvre: the turn's length in steps (then straight on)
    speed: np.ndarray | None = None  # [n] pursuit: its speed (m/s)


#: ``FixedIntruders.behaviour`` codes: how a scenario's intruder moves.
BEHAVIOURS = ("straight", "manoeuvre", "pursuit")


@dataclass(frozen=True)
class StepOutcome:
    """What one step did, per environment."""

    min_surface_distance: np.ndarray  # [B] min over active intruders, the ground and a ceiling (inf: none)
    min_centre_distance: np.ndarray  # [B] centre distance to the nearest-surface intruder (intruders only; inf: none)
    outcome: np.ndarray  # [B] int8: SAFE, WARNING or COLLISION
    reached: np.ndarray  # [B] bool, goal reached (sticky)
    newly_reached: np.ndarray  # [B] bool, reached on this very step
    goal_distance: np.ndarray  # [B] centre distance to the goal after the step
    intruder_surface_distance: np.ndarray | None = None  # [B] min surface distance over intruders alone (inf: none)
    plane_distance: np.ndarray | None = None  # [B] ego surface to the ground / ceiling (negative: through it; inf: none)


def altitude_bands(config: WorldConfig) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest centre altitude (m) per intruder type code, [3] each: drones and birds keep
    ``intruder_floor`` off the ground (and below a ceiling), statics stand on it (centre one radius up);
    ±inf without a ground / ceiling."""
    keep = np.array([config.intruder_floor, config.intruder_floor, config.intruder_radius[2]], dtype=np.float64)
    floor = keep if config.ground else np.full(3, -np.inf)
    top = np.full(3, np.inf) if config.ceiling is None else config.ceiling - keep
    return floor, top


class World:
    """B environments of one ego and up to ``config.max_intruders`` intruders each.

    Args:
        config: world parameters.
        batch_size: number of environments B stepped together.
        spawner: keeps intruders alive (expert or curriculum); ``None`` leaves them to the caller.
    """

    def __init__(self, config: WorldConfig, batch_size: int = 1, spawner: Spawner | None = None):
        if not (isinstance(batch_size, (int, np.integer)) and batch_size >= 1):
            raise InputError(f"batch_size: expected an integer >= 1, got {batch_size!r}")
        self.config = config
        self.batch_size = int(batch_size)
        self.spawner = spawner
        self.rng = np.random.default_rng(0)
        self.state = self._empty_state()
        self._radius_of_type = np.asarray(config.intruder_radius, dtype=np.float64)
        self._floor_of_type, self._top_of_type = altitude_bands(config)
        # the ego's motion model: the point model inline in step(), or a quadrotor (era.world.quadrotor)
        self.quadrotor = Quadrotor(config.quadrotor, config.dt, self.batch_size) if config.dynamics == "quadrotor" else None

    def _empty_state(self) -> WorldState:
        B, M = self.batch_size, self.config.max_intruders
        z3, zm = np.zeros((B, M, 3)), np.zeros((B, M))
        start = np.tile(np.asarray(self.config.start, dtype=np.float64), (B, 1))
        return WorldState(
            ego_pos=start.copy(), ego_vel=np.zeros((B, 3)), start=start.copy(),
            goal=np.tile(np.asarray(self.config.goal, dtype=np.float64), (B, 1)),
            time=np.zeros(B), steps=np.zeros(B, dtype=np.int64), reached=np.zeros(B, dtype=bool),
            intr_pos=z3.copy(), intr_vel=z3.copy(), intr_base_vel=z3.copy(), intr_lat=z3.copy(),
            intr_amp=zm.copy(), intr_omega=zm.copy(), intr_phase=zm.copy(), intr_sin=zm.copy(),
            intr_cos=np.ones((B, M)), intr_sin_dt=zm.copy(), intr_cos_dt=np.ones((B, M)), intr_age=zm.copy(),
            intr_type=np.zeros((B, M), dtype=np.int8), intr_radius=zm.copy(),
            active=np.zeros((B, M), dtype=bool), pinned=np.zeros((B, M), dtype=bool),
            intr_mode=np.full((B, M), -1, dtype=np.int8), intr_ttc=np.full((B, M), np.nan),
            intr_clearance=np.full((B, M), np.nan), ground=self.config.ground, ceiling=self.config.ceiling,
        )

    def reset(self, rng: np.random.Generator, start: np.ndarray | None = None,
              goal: np.ndarray | None = None, fixed: FixedIntruders | None = None) -> WorldState:
        """Clear every environment, put the ego at ``start`` at rest, and let the spawner fill in.

        Args:
            rng: the generator every later random draw of this world comes from.
            start, goal: [B,3] or [3] positions (m); default to the config's.
            fixed: intruders placed first, pinned, in every environment (a scenario's).
        """
        self.rng = rng
        self.state = self._empty_state()
        B = self.batch_size
        if start is not None:
            self.state.ego_pos[:] = check_finite("start", np.broadcast_to(start, (B, 3)))
            self.state.start[:] = self.state.ego_pos
        if goal is not None:
            self.state.goal[:] = check_finite("goal", np.broadcast_to(goal, (B, 3)))
        if fixed is not None and len(fixed.kind):
            n = len(fixed.kind)
            if n > self.config.max_intruders:
                raise InputError(f"intruders: {n} fixed intruders exceed max_intruders = {self.config.max_intruders}")
            b = np.repeat(np.arange(B), n)
            m = np.tile(np.arange(n), B)
            self.spawn(b, m, np.tile(fixed.position, (B, 1)), np.tile(fixed.velocity, (B, 1)),
                       np.tile(fixed.kind, B), np.tile(fixed.amplitude, B), np.tile(fixed.frequency, B),
                       0.0, pinned=True)
            if fixed.behaviour is not None:
                code = np.tile(fixed.behaviour, B)
                tile = lambda a: np.tile(a, B)  # noqa: E731
                turn = code == BEHAVIOURS.index("manoeuvre")
                if turn.any():  # straight, then the turn, then straight on; the speed only kept >= 0
                    self.manoeuvre(b[turn], m[turn], 0.0, 0.0, tile(fixed.turn_at)[turn], tile(fixed.turn_rate)[turn],
                                   tile(fixed.accel)[turn], tile(fixed.turn_steps)[turn], 0.0, np.inf)
                chase = code == BEHAVIOURS.index("pursuit")
                if chase.any():
                    self.pursue(b[chase], m[chase], tile(fixed.turn_rate)[chase], tile(fixed.speed)[chase])
        if self.quadrotor is not None:
            self.quadrotor.reset(self.rng)
        if self.spawner is not None:
            self.spawner.reset(self, self.rng)
        return self.state

    # -- intruders -------------------------------------------------------------------------

    def spawn(self, b: np.ndarray, m: np.ndarray, pos: np.ndarray, vel: np.ndarray, kind: np.ndarray,
              amp: np.ndarray | float = 0.0, freq: np.ndarray | float = 0.0,
              phase: np.ndarray | float = 0.0, lat: np.ndarray | None = None,
              mode: np.ndarray | int = -1, ttc: np.ndarray | float = np.nan,
              clearance: np.ndarray | float = np.nan, pinned: bool = False) -> None:
        """Activate intruder slots ``(b[j], m[j])`` with the given kinematics (arrays of length n).

        ``vel`` is the base velocity; birds oscillate by ``amp·sin(2π·freq·t + phase)`` along ``lat``
        (default: horizontal and perpendicular to ``vel``).
        """
        s = self.state
        n = len(b)
        if n == 0:
            return
        pos = check_finite("intruder position", pos, (n, 3))
        vel = check_finite("intruder velocity", vel, (n, 3))
        kind = np.asarray(kind, dtype=np.int8)
        if kind.shape != (n,) or kind.min() < 0 or kind.max() > 2:
            raise InputError(f"intruder type: expected {n} codes in {{0, 1, 2}}, got {kind!r}")
        # nothing spawns below the floor (statics: into the ground) or above a ceiling
        z = np.clip(pos[:, 2], *self.altitude_band(kind))
        if np.any(z != pos[:, 2]):
            pos = pos.copy()
            pos[:, 2] = z
        if lat is None:
            lat = unit(cross(vel, np.array([0.0, 0.0, 1.0])), np.array([0.0, 1.0, 0.0]))
        omega = 2.0 * np.pi * np.broadcast_to(np.asarray(freq, dtype=np.float64), (n,))
        amp = np.broadcast_to(np.asarray(amp, dtype=np.float64), (n,))
        phase = np.broadcast_to(np.asarray(phase, dtype=np.float64), (n,))
        s.intr_pos[b, m] = pos
        s.intr_base_vel[b, m] = vel
        s.intr_lat[b, m] = lat
        s.intr_amp[b, m] = amp
        s.intr_omega[b, m] = omega
        s.intr_phase[b, m] = phase
        s.intr_sin[b, m] = np.sin(phase)
        s.intr_cos[b, m] = np.cos(phase)
        s.intr_sin_dt[b, m] = np.sin(omega * self.config.dt)
        s.intr_cos_dt[b, m] = np.cos(omega * self.config.dt)
        s.any_oscillation = s.any_oscillation or bool(np.any(amp * omega != 0))
        s.intr_vel[b, m] = vel + (amp * omega * np.cos(phase))[:, None] * lat
        s.intr_age[b, m] = 0.0
        s.intr_type[b, m] = kind
        s.intr_radius[b, m] = self._radius_of_type[kind]
        s.active[b, m] = True
        s.pinned[b, m] = pinned
        s.intr_mode[b, m] = mode
        s.intr_ttc[b, m] = ttc
        s.intr_clearance[b, m] = clearance
        if s.manoeuvre is not None:
            s.manoeuvre.on[b, m] = False
        if s.pursuit is not None:
            s.pursuit.on[b, m] = False

    def pursue(self, b: np.ndarray, m: np.ndarray, turn_rate, speed) -> None:
        """Make active slots ``(b[j], m[j])`` chase the ego (:class:`~era.world.state.Pursuit`): the
        largest turn of their velocity (rad/s) and their speed (m/s, at most the ego's ``v_max``)."""
        s = self.state
        if not self._take_over(b, m, "pursue"):
            return
        speed = np.broadcast_to(np.asarray(speed, np.float64), (len(b),))
        if np.any(speed > self.config.v_max) or np.any(speed <= 0):
            raise InputError(f"pursue: speed must be in (0, v_max = {self.config.v_max}], got {speed.max():.3g}")
        if s.pursuit is None:
            s.pursuit = Pursuit.empty(self.batch_size, self.config.max_intruders)
        if s.manoeuvre is not None:
            s.manoeuvre.on[b, m] = False
        s.pursuit.on[b, m] = True
        s.pursuit.turn_rate[b, m], s.pursuit.speed[b, m] = turn_rate, speed
        s.intr_base_vel[b, m] *= (speed / np.maximum(np.linalg.norm(s.intr_base_vel[b, m], axis=-1), 1e-12))[:, None]
        s.intr_vel[b, m] = s.intr_base_vel[b, m]

    def _take_over(self, b: np.ndarray, m: np.ndarray, what: str) -> bool:
        """Ready active slots for a motion of their own (``what``): their sine is dropped and their
        velocity is their base velocity. False when there are none; InputError for an inactive one."""
        s = self.state
        if len(b) == 0:
            return False
        if not s.active[b, m].all():
            raise InputError(f"{what}: every slot must hold an active intruder")
        s.intr_amp[b, m] = 0.0
        s.intr_vel[b, m] = s.intr_base_vel[b, m]
        return True

    def manoeuvre(self, b: np.ndarray, m: np.ndarray, turn_rate, accel, steps, next_turn_rate, next_accel,
                  next_steps, speed_lo, speed_hi) -> None:
        """Make active slots ``(b[j], m[j])`` manoeuvre (:class:`~era.world.state.Manoeuvres`): the
        current segment (yaw rate rad/s, speed change m/s², its length in steps), the next one, and
        the speed band (m/s). A manoeuvring intruder does not oscillate (a bird drops its sine)."""
        s = self.state
        if not self._take_over(b, m, "manoeuvre"):
            return
        if s.manoeuvre is None:
            s.manoeuvre = Manoeuvres.empty(self.batch_size, self.config.max_intruders)
        mv = s.manoeuvre
        mv.on[b, m] = True
        mv.turn_rate[b, m], mv.accel[b, m], mv.steps_left[b, m] = turn_rate, accel, steps
        mv.next_turn_rate[b, m], mv.next_accel[b, m], mv.next_steps[b, m] = next_turn_rate, next_accel, next_steps
        mv.speed_lo[b, m], mv.speed_hi[b, m] = speed_lo, speed_hi

    def altitude_band(self, kind: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest centre altitude (m) intruders of types ``kind`` (any shape) may take:
        ``intruder_floor`` above the ground for drones and birds, one radius for statics (standing
        on it), as far below a ceiling; ±inf without a ground / ceiling."""
        kind = np.asarray(kind, dtype=np.intp)
        return self._floor_of_type[kind], self._top_of_type[kind]

    def despawn(self, mask: np.ndarray) -> None:
        """Deactivate the intruder slots where ``mask`` [B,M] is true."""
        s = self.state
        s.active &= ~mask
        s.intr_mode[mask] = -1
        s.intr_base_vel[mask] = 0.0  # parked: inactive slots stay put
        s.intr_amp[mask] = 0.0
        if s.manoeuvre is not None:
            s.manoeuvre.on[mask] = False
        if s.pursuit is not None:
            s.pursuit.on[mask] = False

    # -- stepping --------------------------------------------------------------------------

    def truth(self) -> Truth:
        """A copy of every body's true state and motion model, for privileged planners only."""
        return Truth.snapshot(self.config, self.state, *self.altitude_band(self.state.intr_type))

    def surface_distances(self) -> np.ndarray:
        """[B,M] surface distances from the ego to every intruder slot (inf where inactive)."""
        s = self.state
        return surface_distances(s.ego_pos, self.config.ego_radius, s.intr_pos, s.intr_radius, s.active)

    def plane_distances(self) -> np.ndarray:
        """[B] ego surface to the nearer of the ground (z = 0) and a ceiling: ``z − r_ego`` and
        ``ceiling − z − r_ego``; negative while the ego is through it; inf when the world has neither."""
        cfg, z = self.config, self.state.ego_pos[:, 2]
        d = z - cfg.ego_radius if cfg.ground else np.full(self.batch_size, np.inf)
        if cfg.ceiling is not None:
            d = np.minimum(d, cfg.ceiling - z - cfg.ego_radius)
        return d

    def _keep_intruders_in_band(self) -> None:
        """Hold every intruder whose motion took it below the floor (or above a ceiling) at that bound,
        its vertical velocity toward the plane removed (it slides along it). Vectorised over all slots."""
        cfg, s = self.config, self.state
        if not cfg.ground and cfg.ceiling is None:
            return
        keep_in_band(s.intr_pos, (s.intr_base_vel, s.intr_vel), s.active, *self.altitude_band(s.intr_type))

    def step(self, command: np.ndarray) -> StepOutcome:
        """Advance every environment by ``dt`` under velocity commands [B,3] (m/s)."""
        cfg, s = self.config, self.state
        cmd = check_finite("command", command, (self.batch_size, 3))
        cmd = speed_clip(cmd, cfg.v_max)
        if self.quadrotor is None:
            s.ego_vel += speed_clip(cmd - s.ego_vel, cfg.a_max * cfg.dt)
            s.ego_pos += s.ego_vel * cfg.dt
        else:
            self.quadrotor.step(s.ego_pos, s.ego_vel, cmd)

        # intruders: base velocity plus the exact displacement of the sinusoidal oscillation,
        # its phase advanced by a rotation (no trigonometric call per step)
        s.intr_pos += s.intr_base_vel * cfg.dt
        if s.any_oscillation:
            sin_new = s.intr_sin * s.intr_cos_dt + s.intr_cos * s.intr_sin_dt
            cos_new = s.intr_cos * s.intr_cos_dt - s.intr_sin * s.intr_sin_dt
            s.intr_pos += (s.intr_amp * (sin_new - s.intr_sin))[..., None] * s.intr_lat
            s.intr_vel[:] = s.intr_base_vel + (s.intr_amp * s.intr_omega * cos_new)[..., None] * s.intr_lat
            s.intr_sin, s.intr_cos = sin_new, cos_new
        else:
            s.intr_vel[:] = s.intr_base_vel
        self._keep_intruders_in_band()
        if s.manoeuvre is not None:  # the velocity the next step flies (and the event list reports)
            steer(s.manoeuvre, s.intr_base_vel, cfg.dt)
            on = s.manoeuvre.on
            s.intr_vel[on] = s.intr_base_vel[on]
        if s.pursuit is not None and s.pursuit.on.any():  # toward where the ego is now
            p = s.pursuit
            on = p.on
            s.intr_base_vel[on] = pursue(p.turn_rate[on] * cfg.dt, p.speed[on], s.intr_base_vel[on], s.intr_pos[on],
                                         np.broadcast_to(s.ego_pos[:, None, :], s.intr_pos.shape)[on])
            s.intr_vel[on] = s.intr_base_vel[on]
        s.intr_age += cfg.dt
        s.time += cfg.dt
        s.steps += 1

        sd = self.surface_distances()
        if sd.shape[1]:
            nearest = np.argmin(sd, axis=1)
            d_min = sd[np.arange(self.batch_size), nearest]
            centre = d_min + cfg.ego_radius + s.intr_radius[np.arange(self.batch_size), nearest]
        else:
            d_min = centre = np.full(self.batch_size, np.inf)
        plane = self.plane_distances()
        surface = np.minimum(d_min, plane)
        gdiff = s.goal - s.ego_pos
        goal_distance = np.sqrt(np.einsum("bk,bk->b", gdiff, gdiff))
        now = goal_distance < cfg.goal_radius
        newly = now & ~s.reached
        s.reached |= now
        outcome = StepOutcome(
            min_surface_distance=surface, min_centre_distance=centre,
            outcome=classify(surface, cfg.warning_distance), reached=s.reached.copy(), newly_reached=newly,
            goal_distance=goal_distance, intruder_surface_distance=d_min, plane_distance=plane,
        )
        if self.spawner is not None:
            self.spawner.update(self, self.rng)
        return outcome
