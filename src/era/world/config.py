"""The world's configs: the arena and its parameters (``V_MAX``), the ego's dynamics, events, the nominal
velocity and the VPF teacher's field, rewards, goals, perception. The spawner families' configs are in
:mod:`era.world.spawners.config`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from era.codes import INTRUDER_CAP
from era.config import (
    require_integer,
    require_non_negative,
    require_positive,
    require_vector3,
)
from era.errors import ConfigError

#: Ego motion models (``WorldConfig.dynamics``).
DYNAMICS = ("point", "quadrotor")


#: Gravitational acceleration (m/s^2).
GRAVITY = 9.81

#: The ego's speed limit (m/s): ``WorldConfig.v_max``'s default, and the default of every config and
#: controller that clips to it (the one place this number is written).
V_MAX = 5.0
#: The sensing radius (m): ``EventConfig.sensing_radius``'s default, and the VPF teacher's range.
SENSING_RADIUS = 5.0


@dataclass(frozen=True)
class QuadrotorConfig:
    """The vectorised quadrotor between the velocity command and the motion (``era.world.quadrotor``):
    a PX4-like velocity loop (PI on the velocity error -> desired acceleration -> thrust vector with
    tilt and thrust limits), a first-order attitude / thrust response, linear drag, optional gusts."""

    kp_xy: float = 1.8
    """Horizontal velocity-loop gain (1/s), PX4's MPC_XY_VEL_P_ACC."""
    ki_xy: float = 0.4
    """Horizontal velocity-loop integral gain (1/s^2), PX4's MPC_XY_VEL_I_ACC."""
    kp_z: float = 4.0
    """Vertical velocity-loop gain (1/s), PX4's MPC_Z_VEL_P_ACC."""
    ki_z: float = 2.0
    """Vertical velocity-loop integral gain (1/s^2), PX4's MPC_Z_VEL_I_ACC."""
    integral_limit: float = 3.0
    """The integral term's acceleration is clipped to this norm (m/s^2; anti-windup)."""
    thrust_to_weight: float = 2.0
    """Largest collective thrust over weight."""
    min_thrust_to_weight: float = 0.1
    """Smallest collective thrust over weight (the motors keep spinning)."""
    tilt_max_deg: float = 35.0
    """Largest tilt of the thrust vector from vertical (deg), PX4's MPC_TILTMAX_AIR."""
    attitude_tau: float = 0.1
    """Time constant of the attitude response: the thrust vector's horizontal part follows its setpoint (s)."""
    thrust_tau: float = 0.03
    """Time constant of the collective-thrust (motor) response: the vertical part follows its setpoint (s)."""
    drag: float = 0.3
    """Horizontal linear drag per unit mass on the air-relative velocity (1/s)."""
    drag_z: float = 0.6
    """Vertical linear drag per unit mass (1/s; the rotors' induced inflow makes it larger)."""
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Mean wind (m/s)."""
    gust_std: float = 0.0
    """Stationary std of each gust component, an Ornstein-Uhlenbeck process about the mean (m/s; 0: none)."""
    gust_tau: float = 2.0
    """Correlation time of the gusts (s)."""
    substeps: int = 2
    """Integration substeps per world step."""

    def __post_init__(self) -> None:
        require_positive(self, "kp_xy", "kp_z", "attitude_tau", "thrust_tau", "gust_tau", "tilt_max_deg")
        require_non_negative(self, "ki_xy", "ki_z", "integral_limit", "drag", "drag_z", "gust_std", "min_thrust_to_weight")
        require_vector3(self, "wind")
        require_integer(self, 1, "substeps")
        if not (isinstance(self.thrust_to_weight, (int, float)) and self.thrust_to_weight > 1.0):
            raise ConfigError("thrust_to_weight", self.thrust_to_weight, "a number > 1 (it must be able to hover)")
        if not self.min_thrust_to_weight < 1.0:
            raise ConfigError("min_thrust_to_weight", self.min_thrust_to_weight, "a number in [0, 1)")
        if not self.tilt_max_deg < 90.0:
            raise ConfigError("tilt_max_deg", self.tilt_max_deg, "an angle in (0, 90) deg")


@dataclass(frozen=True)
class WorldConfig:
    """The vectorised sphere world."""

    dt: float = 0.05
    """Physics step (s)."""
    start: tuple[float, float, float] = (0.0, 0.0, 1.5)
    """Default ego start (m)."""
    goal: tuple[float, float, float] = (50.0, 20.0, 5.0)
    """Default goal (m)."""
    ego_radius: float = 0.25
    """Ego sphere radius (m)."""
    v_max: float = V_MAX
    """Commanded speed is clipped to this norm (m/s)."""
    a_max: float = 10.0
    """Acceleration limit of the velocity-tracking ego (m/s^2)."""
    intruder_radius: tuple[float, float, float] = (0.30, 0.15, 0.30)
    """Radius of a drone, bird and static intruder (m), indexed by type code."""
    goal_radius: float = 2.0
    """The goal is reached when the ego centre is this close (m)."""
    warning_distance: float = 1.0
    """A step is a warning when the min surface distance is below this (m), the paper's Fig. 6 line."""
    max_intruders: int = INTRUDER_CAP
    """Intruder slots per environment."""
    ground: bool = True
    """The plane z = 0 is a body: the ego's surface below it is a collision, within ``warning_distance``
    of it a warning. The ego is not stopped by it (it may fly through; every such step is a collision)."""
    ceiling: float | None = None
    """Altitude of a ceiling plane (m), a body like the ground; None: no ceiling."""
    intruder_floor: float = 0.5
    """Drones and birds keep their centre at least this high (m) (and this far below a ceiling): spawned
    above it and held at it when their motion would take them lower; statics stand on the ground or above."""
    dynamics: str = "point"
    """The ego's motion model: ``point`` (velocity tracking under ``a_max``) or ``quadrotor``
    (``era.world.quadrotor``: a PX4-like velocity loop, tilt and thrust limits, attitude lag, drag)."""
    quadrotor: QuadrotorConfig = field(default_factory=QuadrotorConfig)
    """The quadrotor's parameters (used with ``dynamics = "quadrotor"``)."""

    def __post_init__(self) -> None:
        require_positive(self, "dt", "ego_radius", "v_max", "a_max", "goal_radius", "warning_distance")
        require_vector3(self, "start")
        require_vector3(self, "goal")
        require_vector3(self, "intruder_radius")
        if min(self.intruder_radius) <= 0:
            raise ConfigError("intruder_radius", self.intruder_radius, "three radii > 0")
        if not (isinstance(self.max_intruders, int) and 0 <= self.max_intruders <= INTRUDER_CAP):
            raise ConfigError("max_intruders", self.max_intruders, f"an integer in [0, {INTRUDER_CAP}]")
        if not isinstance(self.ground, bool):
            raise ConfigError("ground", self.ground, "true or false")
        require_non_negative(self, "intruder_floor")
        if self.dynamics not in DYNAMICS:
            raise ConfigError("dynamics", self.dynamics, f"one of {', '.join(DYNAMICS)}")
        if self.ceiling is not None:
            room = 2.0 * max(self.intruder_floor, max(self.intruder_radius), self.ego_radius)
            if not (isinstance(self.ceiling, (int, float)) and not isinstance(self.ceiling, bool)
                    and math.isfinite(self.ceiling) and self.ceiling > room):
                raise ConfigError("ceiling", self.ceiling, f"None or an altitude > {room:g} m (room for every body)")


@dataclass(frozen=True)
class EventConfig:
    """Event extraction and triggers."""

    sensing_radius: float = SENSING_RADIUS
    """Distance trigger: intruders whose centre is closer than this enter the event list (m); so do the
    ground and a ceiling, as one event each, while the ego centre's distance to the plane is below it."""
    semantic_trigger: str = "none"
    """Extra trigger OR-ed with the distance one: ``none`` or ``closing`` (a collision-course
    intruder beyond the sensing radius)."""
    closing_horizon: float = 1.5
    """``closing`` trigger: time to closest approach below this (s) ..."""
    closing_miss: float = 1.5
    """... with a predicted centre miss distance below this (m) ..."""
    closing_range: float = 12.0
    """... and a centre distance below this (m)."""

    def __post_init__(self) -> None:
        require_positive(self, "sensing_radius", "closing_horizon", "closing_range")
        require_non_negative(self, "closing_miss")
        if self.semantic_trigger not in ("none", "closing"):
            raise ConfigError("semantic_trigger", self.semantic_trigger, "'none' or 'closing'")


@dataclass(frozen=True)
class NominalConfig:
    """The goal-directed base velocity that residual actions are added to."""

    gain: float = 3.0
    """Attraction speed toward the goal (m/s)."""
    slowdown_radius: float = 3.0
    """Inside this distance to the goal the attraction shrinks linearly (m)."""

    def __post_init__(self) -> None:
        require_positive(self, "gain", "slowdown_radius")


#: Default VPF ground repulsion gain (m^3/s): ``4/h^2`` is 1.8 m/s up at the 1.5 m start altitude,
#: 16 m/s (clipped to v_max) at 0.5 m. Chosen by measurement (docs/definitions.md): on medium
#: benchmark episodes the ego's bottom was below z = 0 on 0.6-0.9 % of steps (gain 1: 1.8 %, the
#: paper's field without ground repulsion: 72 %), and a 40 m flight at 1.5 m with no intruder
#: peaks at 3.6 m (gain 1: 2.5 m, gain 6: 4.0 m) and takes 263 steps (258 without ground repulsion).
GROUND_GAIN = 4.0


@dataclass(frozen=True)
class VPFConfig:
    """The virtual-potential-field teacher (the authors' gains); with the world's configs, below both the
    controllers that fly it and retrieval's coverage fallback that holds it."""

    nominal: NominalConfig = field(default_factory=NominalConfig)
    repulsion_gain: float = 15.0
    """Repulsion magnitude ``gain / d^2`` from each intruder within range (d: centre distance)."""
    sensing_radius: float = SENSING_RADIUS
    """Intruders farther than this repel nothing (m)."""
    min_distance: float = 0.05
    """Centre distances are floored here so the repulsion stays finite (m)."""
    tangential_gain: float = 0.6
    """Tangential push, as a fraction of the repulsion, applied on a dead-lock."""
    deadlock_speed: float = 1.0
    """A dead-lock: the command's component across the nearest threat's bearing is below this (m/s)."""
    v_max: float = V_MAX
    """Command speed limit (m/s)."""
    ground_gain: float = GROUND_GAIN
    """Repulsion ``ground_gain / h^2`` straight away from the ground (up) or a ceiling (down), h: the ego
    centre's distance to the plane (floored at ``min_distance``); 0 ignores planes (``paper()``)."""

    def __post_init__(self) -> None:
        require_positive(self, "repulsion_gain", "sensing_radius", "min_distance", "v_max")
        require_non_negative(self, "tangential_gain", "deadlock_speed", "ground_gain")

    @classmethod
    def paper(cls, **overrides: Any) -> "VPFConfig":
        """The authors' teacher as published: intruder repulsion only, blind to the ground and a ceiling."""
        return cls(**{"ground_gain": 0.0, **overrides})


@dataclass(frozen=True)
class RewardConfig:
    """Per-step reward shaping (the first four are the authors')."""

    progress_gain: float = 0.1
    """Times the decrease of goal distance, on safe steps."""
    clear_bonus: float = 0.5
    """When nothing is in range."""
    collision_penalty: float = 10.0
    """Subtracted on a collision step."""
    goal_bonus: float = 100.0
    """Added on the step the goal is reached."""

    def __post_init__(self) -> None:
        require_non_negative(self, "progress_gain", "clear_bonus", "collision_penalty", "goal_bonus")


@dataclass(frozen=True)
class GoalSamplingConfig:
    """Seeded benchmark goals: the default goal rotated about the start."""

    yaw_deg: float = 30.0
    """Uniform yaw in ±this (deg)."""
    altitude_jitter: float = 2.0
    """Uniform altitude offset in ±this (m)."""

    def __post_init__(self) -> None:
        require_non_negative(self, "yaw_deg", "altitude_jitter")


@dataclass(frozen=True)
class PerceptionConfig:
    """Imperfect perception between the world and the controller (``era.world.perception``): what a
    controller sees is the true intruder set after these faults; collisions are judged on the truth.
    The ego's own velocity and goal offset (IMU / navigation) are not perturbed."""

    position_noise: float = 0.0
    """Std of the Gaussian noise on an intruder's perceived position at zero range (m)."""
    position_noise_per_m: float = 0.0
    """Growth of that std per metre of range (m/m)."""
    velocity_noise: float = 0.0
    """Std of the Gaussian noise on an intruder's perceived velocity at zero range (m/s)."""
    velocity_noise_per_m: float = 0.0
    """Growth of that std per metre of range ((m/s)/m)."""
    dropout: float = 0.0
    """Probability that a true intruder is missed on a step (independent per intruder and step)."""
    false_positive: float = 0.0
    """Probability of a phantom drone on a step (at most one per step)."""
    false_positive_range: float = 5.0
    """Phantoms appear uniformly within this range of the ego (m), with a random velocity up to 3 m/s."""
    latency: int = 0
    """Intruder detections are this many steps old (positions and velocities as perceived then)."""
    fov_deg: float = 360.0
    """Full field-of-view angle about the ego's heading (its velocity; the goal direction when slower
    than 0.5 m/s) (deg); 360: all around."""

    def __post_init__(self) -> None:
        require_non_negative(self, "position_noise", "position_noise_per_m", "velocity_noise", "velocity_noise_per_m")
        for name in ("dropout", "false_positive"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ConfigError(name, v, "a probability in [0, 1]")
        require_positive(self, "false_positive_range")
        require_integer(self, 0, "latency")
        if not (isinstance(self.fov_deg, (int, float)) and 0.0 < self.fov_deg <= 360.0):
            raise ConfigError("fov_deg", self.fov_deg, "an angle in (0, 360]")

    @property
    def clean(self) -> bool:
        """True when no fault is set (the observation passes through untouched)."""
        return self == PerceptionConfig()


#: ``era bench --perception``: named perception presets.
PERCEPTION_PRESETS: dict[str, PerceptionConfig] = {
    "clean": PerceptionConfig(),
    "noisy": PerceptionConfig(position_noise=0.05, position_noise_per_m=0.02, velocity_noise=0.1,
                              velocity_noise_per_m=0.05, dropout=0.05, false_positive=0.02, latency=1),
    "degraded": PerceptionConfig(position_noise=0.1, position_noise_per_m=0.05, velocity_noise=0.3,
                                 velocity_noise_per_m=0.1, dropout=0.2, false_positive=0.1, latency=3,
                                 fov_deg=120.0),
}

#: Each of ``degraded``'s faults alone, on otherwise clean perception (``degraded-FAULT``): which of
#: them a method survives, and which compound.
DEGRADED_FAULTS: dict[str, tuple[str, ...]] = {
    "fov": ("fov_deg",), "dropout": ("dropout",), "latency": ("latency",),
    "noise": ("position_noise", "position_noise_per_m", "velocity_noise", "velocity_noise_per_m"),
    "phantoms": ("false_positive",),
}
PERCEPTION_PRESETS.update({
    f"degraded-{fault}": PerceptionConfig(**{f: getattr(PERCEPTION_PRESETS["degraded"], f) for f in fields_})
    for fault, fields_ in DEGRADED_FAULTS.items()})
