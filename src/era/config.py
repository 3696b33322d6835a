"""Every default of the project, in one place (DESIGN.md §1–6).

Each config is a frozen dataclass; ``__post_init__`` refuses out-of-range values with a
:class:`~era.errors.ConfigError` that names the field. Units: metres, seconds, m/s.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from typing import Any

from .errors import ConfigError

#: Intruder type codes ``c`` of the event vector.
DRONE, BIRD, STATIC = 0, 1, 2
INTRUDER_TYPES = {"drone": DRONE, "bird": BIRD, "static": STATIC}
#: Event type codes of the world's planes: the ground (z = 0) and the optional ceiling. Their event is
#: the plane's nearest point, straight below (ground) or above (ceiling) the ego, at rest.
GROUND, CEILING = 3, 4
SURFACE_TYPES = {"ground": GROUND, "ceiling": CEILING}
#: Every valid type code ``c`` of an event (intruders, then planes).
EVENT_TYPES = (DRONE, BIRD, STATIC, GROUND, CEILING)

#: Per-step outcome codes.
SAFE, WARNING, COLLISION = 0, 1, 2

#: Hard ceiling on intruder slots per environment (the curriculum keeps at most 25 active).
INTRUDER_CAP = 25

EVENT_DIM = 13

#: Largest magnitude an observation may hold (m, m/s). Anything beyond is not a physical scene
#: and is refused: it would also overflow float32 inside the encoder.
MAX_MAGNITUDE = 1e6


def _positive(cfg: Any, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ConfigError(name, value, "a finite number > 0")


def _non_negative(cfg: Any, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ConfigError(name, value, "a finite number >= 0")


def _integer(cfg: Any, minimum: int, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= minimum):
            raise ConfigError(name, value, f"an integer >= {minimum}")


def _range(cfg: Any, name: str, lo: float = 0.0, hi: float = math.inf, positive: bool = True) -> None:
    value = getattr(cfg, name)
    ok = (
        isinstance(value, tuple)
        and len(value) == 2
        and all(isinstance(v, (int, float)) and math.isfinite(v) for v in value)
        and lo <= value[0] <= value[1] <= hi
        and (not positive or value[0] > 0 or lo < 0)
    )
    if not ok:
        raise ConfigError(name, value, f"a pair (low, high) with {lo} <= low <= high <= {hi}")


def _vector3(cfg: Any, name: str) -> None:
    value = getattr(cfg, name)
    if not (
        isinstance(value, tuple)
        and len(value) == 3
        and all(isinstance(v, (int, float)) and math.isfinite(v) for v in value)
    ):
        raise ConfigError(name, value, "three finite numbers")


def _probabilities(cfg: Any, name: str, n: int) -> None:
    value = getattr(cfg, name)
    ok = (
        isinstance(value, tuple)
        and len(value) == n
        and all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in value)
        and abs(sum(value) - 1.0) < 1e-6
    )
    if not ok:
        raise ConfigError(name, value, f"{n} non-negative probabilities summing to 1")


#: Ego motion models (``WorldConfig.dynamics``).
DYNAMICS = ("point", "quadrotor")

#: Gravitational acceleration (m/s^2).
GRAVITY = 9.81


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
        _positive(self, "kp_xy", "kp_z", "attitude_tau", "thrust_tau", "gust_tau", "tilt_max_deg")
        _non_negative(self, "ki_xy", "ki_z", "integral_limit", "drag", "drag_z", "gust_std", "min_thrust_to_weight")
        _vector3(self, "wind")
        _integer(self, 1, "substeps")
        if not (isinstance(self.thrust_to_weight, (int, float)) and self.thrust_to_weight > 1.0):
            raise ConfigError("thrust_to_weight", self.thrust_to_weight, "a number > 1 (it must be able to hover)")
        if not self.min_thrust_to_weight < 1.0:
            raise ConfigError("min_thrust_to_weight", self.min_thrust_to_weight, "a number in [0, 1)")
        if not self.tilt_max_deg < 90.0:
            raise ConfigError("tilt_max_deg", self.tilt_max_deg, "an angle in (0, 90) deg")


@dataclass(frozen=True)
class WorldConfig:
    """The vectorised sphere world (DESIGN §1)."""

    dt: float = 0.05
    """Physics step (s)."""
    start: tuple[float, float, float] = (0.0, 0.0, 1.5)
    """Default ego start (m)."""
    goal: tuple[float, float, float] = (50.0, 20.0, 5.0)
    """Default goal (m)."""
    ego_radius: float = 0.25
    """Ego sphere radius (m)."""
    v_max: float = 5.0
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
    """Ego motion model: ``point`` (velocity tracking under ``a_max``) or ``quadrotor`` (``quadrotor``'s model)."""
    quadrotor: QuadrotorConfig = field(default_factory=QuadrotorConfig)
    """The quadrotor's parameters (used with ``dynamics = "quadrotor"``)."""

    def __post_init__(self) -> None:
        _positive(self, "dt", "ego_radius", "v_max", "a_max", "goal_radius", "warning_distance")
        _vector3(self, "start")
        _vector3(self, "goal")
        _vector3(self, "intruder_radius")
        if min(self.intruder_radius) <= 0:
            raise ConfigError("intruder_radius", self.intruder_radius, "three radii > 0")
        if not (isinstance(self.max_intruders, int) and 0 <= self.max_intruders <= INTRUDER_CAP):
            raise ConfigError("max_intruders", self.max_intruders, f"an integer in [0, {INTRUDER_CAP}]")
        if not isinstance(self.ground, bool):
            raise ConfigError("ground", self.ground, "true or false")
        _non_negative(self, "intruder_floor")
        if self.dynamics not in DYNAMICS:
            raise ConfigError("dynamics", self.dynamics, f"one of {', '.join(DYNAMICS)}")
        if self.ceiling is not None:
            room = 2.0 * max(self.intruder_floor, max(self.intruder_radius), self.ego_radius)
            if not (isinstance(self.ceiling, (int, float)) and not isinstance(self.ceiling, bool)
                    and math.isfinite(self.ceiling) and self.ceiling > room):
                raise ConfigError("ceiling", self.ceiling, f"None or an altitude > {room:g} m (room for every body)")


@dataclass(frozen=True)
class EventConfig:
    """Event extraction and triggers (DESIGN §2)."""

    sensing_radius: float = 5.0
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
        _positive(self, "sensing_radius", "closing_horizon", "closing_range")
        _non_negative(self, "closing_miss")
        if self.semantic_trigger not in ("none", "closing"):
            raise ConfigError("semantic_trigger", self.semantic_trigger, "'none' or 'closing'")


@dataclass(frozen=True)
class NominalConfig:
    """The goal-directed base velocity that residual actions are added to (DESIGN §3)."""

    gain: float = 3.0
    """Attraction speed toward the goal (m/s)."""
    slowdown_radius: float = 3.0
    """Inside this distance to the goal the attraction shrinks linearly (m)."""

    def __post_init__(self) -> None:
        _positive(self, "gain", "slowdown_radius")


#: Default VPF ground repulsion gain (m^3/s): ``4/h^2`` is 1.8 m/s up at the 1.5 m start altitude,
#: 16 m/s (clipped to v_max) at 0.5 m. Chosen by measurement (README, Definitions): on medium
#: benchmark episodes the ego's bottom was below z = 0 on 0.6-0.9 % of steps (gain 1: 1.8 %, the
#: paper's field without ground repulsion: 72 %), and a 40 m flight at 1.5 m with no intruder
#: peaks at 3.6 m (gain 1: 2.5 m, gain 6: 4.0 m) and takes 263 steps (258 without ground repulsion).
GROUND_GAIN = 4.0


@dataclass(frozen=True)
class VPFConfig:
    """The virtual-potential-field teacher (DESIGN §4.1; the authors' gains)."""

    nominal: NominalConfig = field(default_factory=NominalConfig)
    repulsion_gain: float = 15.0
    """Repulsion magnitude ``gain / d^2`` from each intruder within range (d: centre distance)."""
    sensing_radius: float = 5.0
    """Intruders farther than this repel nothing (m)."""
    min_distance: float = 0.05
    """Centre distances are floored here so the repulsion stays finite (m)."""
    tangential_gain: float = 0.6
    """Tangential push, as a fraction of the repulsion, applied on a dead-lock."""
    deadlock_speed: float = 1.0
    """A dead-lock: the command's component across the nearest threat's bearing is below this (m/s)."""
    v_max: float = 5.0
    """Command speed limit (m/s)."""
    ground_gain: float = GROUND_GAIN
    """Repulsion ``ground_gain / h^2`` straight away from the ground (up) or a ceiling (down), h: the ego
    centre's distance to the plane (floored at ``min_distance``); 0 ignores planes (``paper()``)."""

    def __post_init__(self) -> None:
        _positive(self, "repulsion_gain", "sensing_radius", "min_distance", "v_max")
        _non_negative(self, "tangential_gain", "deadlock_speed", "ground_gain")

    @classmethod
    def paper(cls, **overrides: Any) -> "VPFConfig":
        """The authors' teacher as published: intruder repulsion only, blind to the ground and a ceiling."""
        return cls(**{"ground_gain": 0.0, **overrides})


@dataclass(frozen=True)
class FailsafeConfig:
    """The flight-loop failsafe around a controller (``era.controllers.Failsafe``)."""

    max_age_s: float = 0.1
    """An observation stamped more than this before (or after) the failsafe's clock is stale (s;
    two 20 Hz control steps)."""
    last_good_max_age_s: float = 0.3
    """A row's last good observation steers the safe command (VPF) while at most this old (s);
    older, or none yet, the failsafe brakes (commands zero velocity)."""
    speed_tolerance: float = 1e-9
    """A command faster than ``v_max · (1 + this)`` is a bad command (room for rounding in speed clips)."""
    teacher: VPFConfig = field(default_factory=VPFConfig)
    """The VPF teacher behind the safe commands (clipped to the wrapped controller's ``v_max``)."""

    def __post_init__(self) -> None:
        _positive(self, "max_age_s")
        _non_negative(self, "last_good_max_age_s", "speed_tolerance")
        if not isinstance(self.teacher, VPFConfig):
            raise ConfigError("teacher", self.teacher, "a VPFConfig")


@dataclass(frozen=True)
class ExpertSpawnerConfig:
    """Intruders for the expert demonstrations (DESIGN §4.2): few, ahead, intercepting."""

    max_active: int = 5
    spawn_distance: tuple[float, float] = (7.0, 12.0)
    """Spawn distance from the ego (m)."""
    cone_deg: float = 35.0
    """Spawn bearing within this half-angle of the goal direction (deg)."""
    speed: tuple[float, float] = (1.0, 3.0)
    """Intruder speed (m/s)."""
    aim_noise: float = 1.0
    """Std of the random offset of the intercept aim point (m)."""
    type_probs: tuple[float, float, float] = (0.6, 0.2, 0.2)
    """Probability of drone, bird, static."""
    bird_amplitude: tuple[float, float] = (0.2, 0.8)
    """Lateral oscillation amplitude of birds (m)."""
    bird_frequency: tuple[float, float] = (0.3, 1.0)
    """Lateral oscillation frequency of birds (Hz)."""
    pass_margin: float = 1.0
    """An intruder this far behind the ego (along the goal direction) is passed and respawned (m)."""
    despawn_distance: float = 20.0
    """An intruder farther than this is respawned (m)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.max_active, int) and 0 <= self.max_active <= INTRUDER_CAP):
            raise ConfigError("max_active", self.max_active, f"an integer in [0, {INTRUDER_CAP}]")
        _range(self, "spawn_distance")
        _range(self, "speed", positive=False)
        _range(self, "bird_amplitude", positive=False)
        _range(self, "bird_frequency", positive=False)
        _probabilities(self, "type_probs", 3)
        _positive(self, "despawn_distance")
        _non_negative(self, "aim_noise", "pass_margin", "cone_deg")


#: Curriculum profiles: name -> (active intruders, default difficulty). DESIGN §5 / §6.
PROFILES: dict[str, tuple[int, float]] = {
    "easy": (6, 0.2),
    "medium": (10, 0.5),
    "hard": (16, 0.7),
    "extreme": (22, 0.9),
}

ENCOUNTER_MODES = ("collision-course", "near-miss", "crossing", "multi-conflict")


@dataclass(frozen=True)
class CurriculumConfig:
    """The adversarial curriculum spawner (DESIGN §5)."""

    profile: str = "medium"
    """``easy`` / ``medium`` / ``hard`` / ``extreme``: sets the active count and default difficulty."""
    active: int | None = None
    """Active intruders kept alive; ``None`` takes the profile's (6/10/16/22)."""
    difficulty: float | None = None
    """Difficulty in [0, 1]; ``None`` takes the profile's default."""
    ttc: tuple[float, float] = (2.5, 0.25)
    """Time to collision at difficulty 0 and 1 (s)."""
    clearance: tuple[float, float] = (3.0, 0.3)
    """Intended surface clearance of near-miss/crossing encounters at difficulty 0 and 1 (m)."""
    jitter: float = 0.15
    """Relative uniform jitter on the sampled time to collision and clearance."""
    speed: tuple[float, float] = (5.0, 8.0)
    """Intruder approach speed (m/s)."""
    mode_probs: tuple[float, float, float, float] = (0.3, 0.3, 0.25, 0.15)
    """Probability of collision-course, near-miss, crossing, multi-conflict encounters."""
    multi_size: tuple[int, int] = (2, 3)
    """Intruders in one multi-conflict encounter."""
    type_probs: tuple[float, float, float] = (0.6, 0.25, 0.15)
    """Probability of drone, bird, static."""
    bird_amplitude: tuple[float, float] = (0.2, 0.6)
    bird_frequency: tuple[float, float] = (0.3, 1.0)
    frontal_yaw_deg: float = 60.0
    """Collision-course / near-miss intruders come from within this yaw of straight ahead (deg)."""
    pitch_deg: float = 15.0
    """Approach directions tilt by at most this pitch (deg)."""
    nominal_speed: float = 3.0
    """Ego speed assumed when placing static obstacles while the ego is slow (m/s)."""
    min_spawn_distance: float = 1.0
    """No intruder spawns with its centre closer to the ego than this (m)."""
    spawn_interval: float = 0.05
    """At least this long between two encounters spawned in one environment (s)."""
    max_age: float = 8.0
    """Intruders older than this are recycled (s)."""
    despawn_distance: float = 12.0
    """Receding intruders farther than this are recycled (m)."""

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ConfigError("profile", self.profile, f"one of {', '.join(PROFILES)}")
        if self.active is not None and not (isinstance(self.active, int) and 0 <= self.active <= INTRUDER_CAP):
            raise ConfigError("active", self.active, f"an integer in [0, {INTRUDER_CAP}]")
        if self.difficulty is not None and not (
            isinstance(self.difficulty, (int, float)) and 0.0 <= self.difficulty <= 1.0
        ):
            raise ConfigError("difficulty", self.difficulty, "a number in [0, 1]")
        for name in ("ttc", "clearance"):
            value = getattr(self, name)
            if not (isinstance(value, tuple) and len(value) == 2 and all(
                isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in value
            )):
                raise ConfigError(name, value, "a pair (at difficulty 0, at difficulty 1) of numbers > 0")
        _range(self, "speed")
        _range(self, "bird_amplitude", positive=False)
        _range(self, "bird_frequency", positive=False)
        _probabilities(self, "mode_probs", 4)
        _probabilities(self, "type_probs", 3)
        lo, hi = self.multi_size if isinstance(self.multi_size, tuple) and len(self.multi_size) == 2 else (0, -1)
        if not (isinstance(lo, int) and isinstance(hi, int) and 2 <= lo <= hi <= 5):
            raise ConfigError("multi_size", self.multi_size, "a pair of integers 2 <= low <= high <= 5")
        if not (0 <= self.jitter < 1):
            raise ConfigError("jitter", self.jitter, "a number in [0, 1)")
        _positive(self, "nominal_speed", "spawn_interval", "max_age", "despawn_distance")
        _non_negative(self, "frontal_yaw_deg", "pitch_deg", "min_spawn_distance")

    @property
    def active_count(self) -> int:
        return PROFILES[self.profile][0] if self.active is None else self.active

    @property
    def default_difficulty(self) -> float:
        return PROFILES[self.profile][1] if self.difficulty is None else float(self.difficulty)


#: Benchmark blocks of the dilemma family (``era.world.forks``), beside the curriculum profiles.
FORK_BLOCKS = ("fork", "fork-dense")


@dataclass(frozen=True)
class ForkConfig:
    """The dilemma encounters of the ``fork`` / ``fork-dense`` blocks (``era.world.forks``)."""

    kind_probs: tuple[float, float, float, float] = (0.3, 0.25, 0.2, 0.25)
    """Probability of a wall with two openings, a head-on drone, a head-on pair, a crossing pair."""
    ttc: tuple[float, float] = (2.0, 3.5)
    """Time until the ego, on its nominal path, reaches the encounter (s)."""
    speed: tuple[float, float] = (2.0, 6.0)
    """Drone speed (m/s)."""
    nominal_speed: float = 3.0
    """Ego speed along its nominal path the encounter is built for (m/s; the nominal cruise speed)."""
    opening: tuple[float, float] = (1.2, 2.5)
    """Width of each of a wall's two openings, surface to surface (m)."""
    wall_centre: int = 1
    """A wall's centre block has ``2·wall_centre + 1`` statics, centred on the path."""
    wall_outer: int = 3
    """Statics of the wall beyond each opening."""
    wall_spacing: float = 0.1
    """Surface gap between neighbouring statics of a wall (m; under the ego's diameter: impassable)."""
    pair_spacing: tuple[float, float] = (0.6, 1.0)
    """Centre distance of a head-on pair's two drones (m; too close to pass between)."""
    crossing_yaw_deg: tuple[float, float] = (60.0, 110.0)
    """A crossing pair comes from ±this bearing off the path (deg)."""
    pass_margin: float = 1.0
    """An encounter member this far behind the ego (along the goal direction) is passed (m)."""
    max_age: float = 8.0
    """Encounter members older than this are removed (s)."""
    gap: float = 1.0
    """Time between the end of one encounter and the next (s)."""
    first_delay: float = 0.5
    """Time from reset to the first encounter (s)."""
    min_goal_distance: float = 12.0
    """No new encounter while the goal is closer than this (m)."""
    background: str = "medium"
    """Curriculum profile of ``fork-dense``'s background traffic."""

    def __post_init__(self) -> None:
        _probabilities(self, "kind_probs", 4)
        _range(self, "ttc")
        _range(self, "speed")
        _range(self, "opening")
        _range(self, "pair_spacing")
        _range(self, "crossing_yaw_deg", 0.0, 180.0)
        _integer(self, 0, "wall_centre", "wall_outer")
        _positive(self, "nominal_speed", "max_age")
        _non_negative(self, "wall_spacing", "pass_margin", "gap", "first_delay", "min_goal_distance")
        if self.background not in PROFILES:
            raise ConfigError("background", self.background, f"one of {', '.join(PROFILES)}")


@dataclass(frozen=True)
class RewardConfig:
    """Per-step reward shaping (DESIGN §5; the first four are the authors')."""

    progress_gain: float = 0.1
    """Times the decrease of goal distance, on safe steps."""
    clear_bonus: float = 0.5
    """When nothing is in range."""
    collision_penalty: float = 10.0
    """Subtracted on a collision step."""
    goal_bonus: float = 100.0
    """Added on the step the goal is reached."""

    def __post_init__(self) -> None:
        _non_negative(self, "progress_gain", "clear_bonus", "collision_penalty", "goal_bonus")


#: ``DatasetConfig.spawner`` / ``teacher`` / ``episode_rule`` choices.
DATASET_SPAWNERS = ("expert", "curriculum", "mix")
DATASET_TEACHERS = ("vpf", "oracle")
DATASET_RULES = ("reached-only", "all", "trim")


@dataclass(frozen=True)
class DatasetConfig:
    """The demonstration set ERA-0's bank is built from (DESIGN §4.2; coverage: issue 15).

    The default covers what the benchmark flies: ``mix`` flies the VPF teacher under the expert
    spawner in a fifth of the episodes and in the curriculum's medium and extreme profiles (the
    benchmark's blocks) in the rest, up to the benchmark's step limit, and keeps every step of every
    episode (``episode_rule``: measured against the alternatives in the README). :meth:`paper` is the
    paper's gentle expert set (50 episodes, 1000 steps, expert spawner, VPF, goal-reaching
    episodes only), bit for bit the set earlier versions made.
    """

    episodes: int = 100
    """Teacher episodes to fly."""
    max_steps: int = 2000
    """Step limit per episode (the benchmark's)."""
    seed: int = 0
    """Base seed. Expert episode ``j`` has seed ``derive_seed(seed, j)`` (the paper set's) and the default
    goal; curriculum episode ``j`` of profile ``p`` has seed ``derive_seed(seed, "dataset/p", j)`` and the
    goal ``bench.protocol.sample_goal`` draws for block ``"dataset/p"``, episode ``j``: names no benchmark
    (``medium``, ``extreme``) or refinement (``refine``) episode uses."""
    spawner: str = "mix"
    """``expert`` (every episode under the expert spawner), ``curriculum`` (episodes alternate over
    ``profiles``) or ``mix`` (the first ``round(mix_expert_share · episodes)`` expert, the rest curriculum)."""
    teacher: str = "vpf"
    """``vpf`` (the VPF teacher, settings ``vpf``) or ``oracle`` (era's privileged planner, settings
    ``oracle``, planning only against what the event trigger admits: its sensing radius is set to
    ``events.sensing_radius``, so its actions depend only on what ERA sees)."""
    profiles: tuple[str, ...] = ("medium", "extreme")
    """Curriculum profiles the curriculum episodes alternate over (the benchmark's blocks)."""
    mix_expert_share: float = 0.2
    """``mix``: share of the episodes flown under the expert spawner."""
    episode_rule: str = "all"
    """Which pairs are kept: ``reached-only`` (the paper's: goal-reaching episodes, whole), ``all`` (every
    step of every episode, the default) or ``trim`` (every episode, less the decisions whose own or next
    ``trim_horizon − 1`` outcomes include a collision). Measured with one encoder on 30 + 30 benchmark
    episodes: ``all`` and ``reached-only`` alike, ``trim`` much worse (it drops the teacher's recoveries
    from the ground, and ERA then sinks through it), so ``all`` keeps the failing episodes' scenes too."""
    trim_horizon: int = 5
    """H of ``trim`` (as refinement's ``growth_horizon``)."""
    world: WorldConfig = field(default_factory=WorldConfig)
    events: EventConfig = field(default_factory=EventConfig)
    expert: ExpertSpawnerConfig = field(default_factory=ExpertSpawnerConfig)
    """The expert spawner's settings."""
    vpf: VPFConfig = field(default_factory=VPFConfig)
    """The VPF teacher's settings."""
    oracle: OracleConfig = field(default_factory=lambda: OracleConfig(sensing_radius=5.0))
    """The oracle teacher's settings (its ``sensing_radius`` is replaced by ``events.sensing_radius``)."""
    goals: GoalSamplingConfig = field(default_factory=lambda: GoalSamplingConfig())
    """Goal sampling of the curriculum episodes (the benchmark's)."""

    def __post_init__(self) -> None:
        _integer(self, 1, "episodes", "max_steps", "trim_horizon")
        _integer(self, 0, "seed")
        if self.spawner not in DATASET_SPAWNERS:
            raise ConfigError("spawner", self.spawner, f"one of {', '.join(DATASET_SPAWNERS)}")
        if self.teacher not in DATASET_TEACHERS:
            raise ConfigError("teacher", self.teacher, f"one of {', '.join(DATASET_TEACHERS)}")
        if self.episode_rule not in DATASET_RULES:
            raise ConfigError("episode_rule", self.episode_rule, f"one of {', '.join(DATASET_RULES)}")
        p = self.profiles
        if not (isinstance(p, tuple) and p and all(x in PROFILES for x in p)):
            raise ConfigError("profiles", p, f"a non-empty tuple of profiles among {', '.join(PROFILES)}")
        s = self.mix_expert_share
        if not (isinstance(s, (int, float)) and not isinstance(s, bool) and 0.0 <= s <= 1.0):
            raise ConfigError("mix_expert_share", s, "a share in [0, 1]")

    @classmethod
    def paper(cls, **overrides: Any) -> "DatasetConfig":
        """The paper's gentle expert set: 50 VPF episodes of at most 1000 steps under the expert
        spawner, goal-reaching episodes kept whole (``era dataset --mode paper``)."""
        return cls(**{"episodes": 50, "max_steps": 1000, "spawner": "expert", "teacher": "vpf",
                      "episode_rule": "reached-only", **overrides})


@dataclass(frozen=True)
class GoalSamplingConfig:
    """Seeded benchmark goals: the default goal rotated about the start (DESIGN §6)."""

    yaw_deg: float = 30.0
    """Uniform yaw in ±this (deg)."""
    altitude_jitter: float = 2.0
    """Uniform altitude offset in ±this (m)."""

    def __post_init__(self) -> None:
        _non_negative(self, "yaw_deg", "altitude_jitter")


@dataclass(frozen=True)
class PerceptionConfig:
    """Imperfect perception between the world and the controller (``era.perception``): what a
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
        _non_negative(self, "position_noise", "position_noise_per_m", "velocity_noise", "velocity_noise_per_m")
        for name in ("dropout", "false_positive"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ConfigError(name, v, "a probability in [0, 1]")
        _positive(self, "false_positive_range")
        _integer(self, 0, "latency")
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


@dataclass(frozen=True)
class BenchConfig:
    """The benchmark protocol (DESIGN §6)."""

    blocks: tuple[str, ...] = ("medium", "extreme")
    episodes: int = 10
    max_steps: int = 2000
    seed: int = 0
    workers: int = 0
    """Worker processes; 0 uses every core."""
    world: WorldConfig = field(default_factory=WorldConfig)
    events: EventConfig = field(default_factory=EventConfig)
    goals: GoalSamplingConfig = field(default_factory=GoalSamplingConfig)
    scenario_jitter: float = 0.0
    """With a scenario: standard deviation of a seeded Gaussian perturbation of its intruders'
    positions (m) and velocities (m/s), drawn anew for every episode (0: none)."""
    failsafe: bool = False
    """Run every controller inside ``era.controllers.Failsafe`` (rows then carry ``failsafe_rate``)."""
    bootstrap_resamples: int = 2000
    """Bootstrap resamples behind every rate's 95 % interval (``era.bench.stats``); 0: no intervals."""
    deadlock_radius: float = 5.0
    """A deadlock: the episode hit the step limit (the goal not reached) within this distance of the goal (m)."""
    perception: str = "clean"
    """Perception preset the controllers see the world through (``PERCEPTION_PRESETS``: clean / noisy / degraded)."""

    def __post_init__(self) -> None:
        if self.perception not in PERCEPTION_PRESETS:
            raise ConfigError("perception", self.perception, f"one of {', '.join(PERCEPTION_PRESETS)}")
        _non_negative(self, "scenario_jitter")
        if not isinstance(self.failsafe, bool):
            raise ConfigError("failsafe", self.failsafe, "true or false")
        if not self.blocks:
            raise ConfigError("blocks", self.blocks, "at least one block")
        for block in self.blocks:
            if block not in PROFILES and block not in FORK_BLOCKS:
                raise ConfigError("blocks", block, f"one of {', '.join((*PROFILES, *FORK_BLOCKS))}")
        _integer(self, 1, "episodes", "max_steps")
        _integer(self, 0, "seed")
        _integer(self, 0, "workers")
        _integer(self, 0, "bootstrap_resamples")
        if 0 < self.bootstrap_resamples < 100:
            raise ConfigError("bootstrap_resamples", self.bootstrap_resamples, "0 (no intervals) or an integer >= 100")
        _positive(self, "deadlock_radius")


@dataclass(frozen=True)
class RobustnessConfig:
    """``era robustness``: every method on the new blocks under every perception / dynamics condition."""

    blocks: tuple[str, ...] = ("medium", "fork", "fork-dense")
    """Benchmark blocks (curriculum profiles or fork blocks)."""
    conditions: tuple[str, ...] = ("clean/point", "noisy/point", "degraded/point", "clean/quadrotor",
                                   "degraded/quadrotor")
    """``PERCEPTION/DYNAMICS`` pairs; the first is the reference the losses are measured from."""
    episodes: int = 10
    """Episodes per block and condition."""
    max_steps: int = 2000
    """Step limit per episode."""
    seed: int = 0
    """Protocol seed: every condition meets the same episode seeds and goals."""
    workers: int = 0
    """Worker processes; 0 uses every core."""
    bootstrap_resamples: int = 2000
    """Bootstrap resamples behind every interval (0: none)."""

    def __post_init__(self) -> None:
        BenchConfig(blocks=self.blocks)  # the blocks' own check
        if not self.conditions:
            raise ConfigError("conditions", self.conditions, "at least one PERCEPTION/DYNAMICS pair")
        for c in self.conditions:
            perception, _, dynamics = str(c).partition("/")
            if perception not in PERCEPTION_PRESETS or dynamics not in DYNAMICS:
                raise ConfigError("conditions", c, f"PERCEPTION/DYNAMICS with PERCEPTION in "
                                  f"{', '.join(PERCEPTION_PRESETS)} and DYNAMICS in {', '.join(DYNAMICS)}")
        _integer(self, 1, "episodes", "max_steps")
        _integer(self, 0, "seed", "workers", "bootstrap_resamples")


INDEX_KINDS = ("exact", "faiss-flat", "hnsw", "hnsw-sq8", "ivf", "ivf-pq", "sq-fp16", "auto")


@dataclass(frozen=True)
class IndexConfig:
    """Approximate retrieval indexes behind the bank's one ``search`` (FAISS)."""

    auto_threshold: int = 5000
    """``auto``: exact search below this bank size; from it on, the index measured fastest for one
    query at recall@5 ≥ 0.99 (exact, HNSW at the smallest efSearch or IVF at the smallest nprobe that
    reaches it; HNSW whenever within 50 % of the fastest), measured again each time the bank doubles
    and cached in the checkpoint's index file (:mod:`era.index_choice`)."""
    hnsw_m: int = 32
    hnsw_ef_construction: int = 40
    hnsw_ef_search: int = 64
    ivf_nlist: int = 1024
    """Inverted lists (capped at size/39 for small banks)."""
    ivf_nprobe: int = 16
    ivf_train_per_list: int = 256
    """k-means training samples per inverted list (FAISS's default cap; fewer trains a fleet-sized
    bank's lists in minutes instead of an hour)."""
    pq_m: int = 16
    """IVF-PQ: sub-quantizers (must divide the latent dimension) ..."""
    pq_bits: int = 8
    rerank_factor: int = 4
    """... and exact re-ranking of this many times k candidates."""
    threads: int = 1
    """FAISS OpenMP threads (single queries are fastest on one)."""
    recall_floor: float | None = None
    """If set, an index is checked when built (recall@5 on 256 perturbed bank latents) ..."""
    fallback_to_exact: bool = False
    """... and one below the floor is refused, or, if this is true, replaced by exact search."""
    compact_tombstones: float = 0.25
    """Replacing an entry adds its new latent to a FAISS index and tombstones the old one; the
    index is rebuilt once tombstones exceed this fraction of the live entries (replacement
    amortised O(1); 0 rebuilds on every replacement)."""

    def __post_init__(self) -> None:
        if self.recall_floor is not None and not (0.0 <= self.recall_floor <= 1.0):
            raise ConfigError("recall_floor", self.recall_floor, "a recall in [0, 1]")
        _non_negative(self, "compact_tombstones")
        _integer(self, 1, "auto_threshold", "hnsw_m", "hnsw_ef_construction", "hnsw_ef_search", "ivf_nlist",
                 "ivf_nprobe", "ivf_train_per_list", "pq_m", "pq_bits", "rerank_factor", "threads")


@dataclass(frozen=True)
class FallbackConfig:
    """The coverage fallback of an ERA decision (``era.confidence``): the on-board teacher, or a brake."""

    teacher: VPFConfig = field(default_factory=VPFConfig)
    """The VPF teacher flown on the same observation (its command clipped to ERA's ``v_max``)."""
    horizon: float = 0.5
    """The teacher's command is *unsafe* when, held for this long (s) ..."""
    samples: int = 10
    """... and checked at this many evenly spaced instants of it ..."""
    a_max: float = 10.0
    """... with the ego tracking it under this acceleration limit (m/s^2; the world's) and every intruder
    keeping its observed velocity, a predicted surface distance is below 0; then the fallback brakes
    (commands zero velocity) if braking is predicted to keep a larger clearance."""
    ego_radius: float = 0.25
    """Ego radius (m; the world's) ..."""
    intruder_radius: tuple[float, float, float] = (0.30, 0.15, 0.30)
    """... and intruder radii by type code, drone / bird / static (m; the world's)."""

    def __post_init__(self) -> None:
        _positive(self, "horizon", "a_max", "ego_radius")
        _integer(self, 1, "samples")
        _vector3(self, "intruder_radius")
        if min(self.intruder_radius) <= 0:
            raise ConfigError("intruder_radius", self.intruder_radius, "three radii > 0")
        if not isinstance(self.teacher, VPFConfig):
            raise ConfigError("teacher", self.teacher, "a VPFConfig")


@dataclass(frozen=True)
class ERAConfig:
    """The deployed ERA pipeline: retrieve, gate, filter, fuse, and the coverage fallback (DESIGN §4.5–8)."""

    k: int = 5
    """Candidates retrieved per decision."""
    tau: float = 0.1
    """Temperature of ``softmax(−d²/τ + log ρ)`` (the authors' value) ..."""
    tau_from_bank: bool = False
    """... or, if true, the median squared nearest-neighbour distance within the bank (stored)."""
    cws: bool = True
    """Clustered weighted selection; false gives the plain weighted mean ("w/o CWS")."""
    cws_threshold: float = 0.8
    """Cosine similarity that puts two actions in one cluster."""
    stability_filter: bool = True
    """Reject candidates with ΔV ≥ 0 (false accepts every candidate)."""
    backend: str = "auto"
    """Retrieval: ``exact`` (NumPy), ``faiss-flat``, ``hnsw``, ``ivf``, ``hnsw-sq8`` and ``ivf-pq`` (8-bit /
    PQ codes, exact re-ranking), ``sq-fp16`` (float16 codes), or ``auto`` (exact below ``index.auto_threshold``, else the index
    measured fastest at recall@5 ≥ 0.99)."""
    index: IndexConfig = field(default_factory=IndexConfig)
    nominal: NominalConfig = field(default_factory=NominalConfig)
    v_max: float = 5.0
    reliability_floor: float = 0.05
    """Candidates whose reliability ρ is below this are gated out before the softmax; a decision with
    none left flies the coverage fallback (0: no gate)."""
    confidence_fallback: bool = True
    """A decision whose confidence (``era.confidence``) is below the checkpoint's calibrated threshold
    flies the coverage fallback (``fallback``) instead of the retrieved action."""
    confidence_quantile: float = 0.05
    """The calibrated threshold: this quantile of the confidence of held-out bank scenes (each sampled
    entry's own scene, retrieved against the entries of other episodes) ..."""
    confidence_samples: int = 2000
    """... on this many sampled entries (also the sample of nearest-neighbour distances stored)."""
    fallback: FallbackConfig = field(default_factory=FallbackConfig)
    """What the coverage fallback flies."""

    def __post_init__(self) -> None:
        _integer(self, 1, "k", "confidence_samples")
        _positive(self, "tau", "v_max")
        for name in ("reliability_floor", "confidence_quantile"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0.0 <= v < 1.0):
                raise ConfigError(name, v, "a number in [0, 1)")
        if not isinstance(self.confidence_fallback, bool):
            raise ConfigError("confidence_fallback", self.confidence_fallback, "true or false")
        if not (-1.0 <= self.cws_threshold <= 1.0):
            raise ConfigError("cws_threshold", self.cws_threshold, "a cosine in [-1, 1]")
        if self.backend not in INDEX_KINDS:
            raise ConfigError("backend", self.backend, f"one of {', '.join(INDEX_KINDS)}")


@dataclass(frozen=True)
class PretrainConfig:
    """Encoder pretraining ``λ_m L_metric + λ_i L_imitation`` and the offline bank (DESIGN §4.3–6)."""

    epochs: int = 30
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.0
    hidden: int = 128
    latent_dim: int = 128
    lambda_metric: float = 1.0
    lambda_imitation: float = 1.0
    holdout: float = 0.1
    """Fraction of episodes held out for validation."""
    seed: int = 0
    threads: int = 2
    """Torch intra-op threads (fixed, so runs repeat exactly)."""
    dphys_nearest: int = 3
    """D_phys compares the nearest this many intruders of each list ..."""
    dphys_radius: float = 5.0
    """... with proximity ``1 − d/radius`` (m) ..."""
    dphys_speed_scale: float = 5.0
    """... relative velocities divided by this (m/s) ..."""
    dphys_context_weight: float = 0.5
    """... and the ego velocity / goal direction terms weighted by this."""
    ridge: float = 1e-3
    """Ridge factor (times the sample count) of the Ψ, Γ fit."""
    era: ERAConfig = field(default_factory=ERAConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    events: EventConfig = field(default_factory=EventConfig)

    def __post_init__(self) -> None:
        _integer(self, 1, "epochs", "batch_size", "hidden", "latent_dim", "threads", "dphys_nearest")
        _integer(self, 0, "seed")
        _positive(self, "lr", "dphys_radius", "dphys_speed_scale", "ridge")
        _non_negative(self, "weight_decay", "lambda_metric", "lambda_imitation", "dphys_context_weight")
        if not (0.0 < self.holdout < 1.0):
            raise ConfigError("holdout", self.holdout, "a fraction in (0, 1)")


@dataclass(frozen=True)
class RefineConfig:
    """Online refinement under the adversarial curriculum (DESIGN §5)."""

    episodes: int = 700
    save_every: int = 100
    seed: int = 0
    max_steps: int = 1000
    """Step limit of a refinement episode."""
    recalibrate_every: int = 50
    """The coverage-confidence calibration of the bank being refined is recomputed every this many
    episodes (0: never), on its own cadence, so that how often a run writes checkpoints does not
    change what it flies (runs written before this field recalibrated at every checkpoint)."""
    warning_factor: float = 0.5
    """Reliability of the entries used for a warning step is multiplied by this ..."""
    collision_factor: float = 0.01
    """... and by this for a collision step (the authors' factors) ..."""
    rho_min: float = 1e-3
    """... floored here."""
    blame_steps: int = 0
    """Also blame the entries used in this many steps before the bad one."""
    growth_horizon: int = 5
    """H: an executed (z, a) is appended once it and the next H − 1 steps ended safe."""
    merge_distance2: float = 1e-3
    """A new entry within this squared latent distance of an existing one ..."""
    merge_action: float = 0.1
    """... whose action differs by less than this (m/s) is merged into it (not appended)."""
    capacity: int | None = None
    """Bank capacity; when full, a new entry replaces the one ``replacement`` picks."""
    replacement: str = "nearest"
    """``nearest`` (the entry closest to the new one: the most redundant once it arrives; best in
    our comparison), ``least-reliable`` (lowest ρ, the oldest among equals) or ``fifo`` (the oldest)."""
    use_rphys: bool = True
    """Update Ψ from observed transitions (false: the paper's "w/o R_phys" ablation)."""
    label: str = "self"
    """The action a grown entry stores (issue #15): ``self`` (ERA's own executed residual, the paper),
    ``teacher`` (the VPF teacher's residual at the visited state, DAgger) or ``hindsight`` (the residual
    of the sensing-limited oracle planner at the visited state, planned on the world's true state then)."""
    relabel: str = "unsafe"
    """With ``teacher`` / ``hindsight``: which settled engaged decisions get that label: ``unsafe`` (their
    H-step window held a warning or a collision; safe ones grow with ERA's own action) or ``all``."""
    teacher: VPFConfig = field(default_factory=VPFConfig)
    """The teacher of ``label = teacher``."""
    oracle: OracleConfig = field(default_factory=lambda: OracleConfig(sensing_radius=5.0))
    """The planner of ``label = hindsight``: it sees only intruders within the event trigger's 5 m."""
    min_growth_speed: float = 0.0
    """Progress-aware growth: no entry whose command ``‖clip(v_nominal + a)‖`` is below this is appended
    (m/s; 0: no check, the paper) ..."""
    min_growth_progress: float | None = None
    """... nor an own-action entry whose H-step window brought the ego less than this closer to the
    goal (m; None: no check, the paper)."""
    stall_steps: int = 0
    """Progress-aware reliability: a safe engaged step that ends this many steps with less than
    ``stall_progress`` of goal progress (a stall, e.g. a hover beside the goal) ... (0: off, the paper)"""
    stall_progress: float = 0.5
    """... (m) ..."""
    stall_factor: float = 0.5
    """... multiplies the reliability of the entries that shaped it by this."""
    reliability_gate: float = 0.0
    """Absolute reliability: the ERA being refined (and the refined checkpoint) gates out candidates
    below this reliability before the softmax (``ERAConfig.reliability_floor``; 0: no gate, the paper:
    reliability acts only inside the softmax)."""
    psi_window: int = 20000
    """Ψ is refit on the most recent this many engaged transitions ..."""
    psi_ridge: float = 1e-2
    """... shrunk toward the current Ψ by this (times the sample count)."""
    ramp_steps: int = 60000
    """The sigmoid's midpoint is at half this many env steps."""
    schedule_sharpness: float = 10.0
    difficulty_base: float = 0.05
    difficulty_gain: float = 0.85
    success_gain: float = 0.2
    """Difficulty = clip(base + gain·sigmoid(sharpness·(steps/ramp − 0.5)) + success_gain·recent success, 0, 1)."""
    recent_window: int = 10
    """Recent success = mean safe-step rate of this many last episodes."""
    profile_edges: tuple[float, float, float] = (0.25, 0.5, 0.75)
    """Difficulty below these picks easy / medium / hard, above the last extreme (6/10/16/22 intruders)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    events: EventConfig = field(default_factory=EventConfig)
    goals: GoalSamplingConfig = field(default_factory=GoalSamplingConfig)

    def __post_init__(self) -> None:
        _integer(self, 0, "episodes", "seed", "blame_steps")
        _integer(self, 1, "save_every", "max_steps", "psi_window", "ramp_steps", "recent_window")
        _integer(self, 0, "recalibrate_every")
        _integer(self, 2, "growth_horizon")
        if self.episodes and self.save_every > self.episodes:
            raise ConfigError("save_every", self.save_every, f"at most the run's {self.episodes} episodes")
        for name in ("warning_factor", "collision_factor", "rho_min"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v <= 1):
                raise ConfigError(name, v, "a number in (0, 1]")
        _non_negative(self, "merge_distance2", "merge_action", "psi_ridge", "difficulty_base", "difficulty_gain",
                      "success_gain", "schedule_sharpness")
        if self.capacity is not None:
            _integer(self, 1, "capacity")
        if self.replacement not in ("least-reliable", "fifo", "nearest"):
            raise ConfigError("replacement", self.replacement, "'least-reliable', 'fifo' or 'nearest'")
        e = self.profile_edges
        if not (isinstance(e, tuple) and len(e) == 3 and 0 <= e[0] <= e[1] <= e[2] <= 1):
            raise ConfigError("profile_edges", e, "three increasing difficulties in [0, 1]")
        if self.label not in REFINE_LABELS:
            raise ConfigError("label", self.label, f"one of {', '.join(REFINE_LABELS)}")
        if self.relabel not in ("unsafe", "all"):
            raise ConfigError("relabel", self.relabel, "'unsafe' or 'all'")
        if not isinstance(self.teacher, VPFConfig):
            raise ConfigError("teacher", self.teacher, "a VPFConfig")
        if not isinstance(self.oracle, OracleConfig):
            raise ConfigError("oracle", self.oracle, "an OracleConfig")
        _non_negative(self, "min_growth_speed", "stall_progress")
        if self.min_growth_progress is not None:
            _non_negative(self, "min_growth_progress")
        _integer(self, 0, "stall_steps")
        v = self.stall_factor
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v <= 1):
            raise ConfigError("stall_factor", v, "a number in (0, 1]")
        v = self.reliability_gate
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v < 1):
            raise ConfigError("reliability_gate", v, "a number in [0, 1) (ERAConfig.reliability_floor's range)")

    @property
    def mode(self) -> str:
        """``paper`` or ``improved`` when every lever field (:data:`REFINE_LEVERS`) has that mode's
        value, else ``custom``."""
        paper = {f.name: f.default if f.default_factory is MISSING else f.default_factory()
                 for f in fields(self) if f.name in REFINE_LEVERS}
        for name, values in (("paper", {}), ("improved", IMPROVED_REFINEMENT)):
            if all(getattr(self, f) == values.get(f, paper[f]) for f in REFINE_LEVERS):
                return name
        return "custom"

    @classmethod
    def paper(cls, **overrides: Any) -> "RefineConfig":
        """The paper's refinement (the field defaults): ERA's own safe actions grow the bank."""
        return cls(**overrides)

    @classmethod
    def improved(cls, **overrides: Any) -> "RefineConfig":
        """Our refinement (issue #15): :data:`IMPROVED_REFINEMENT` on top of the defaults."""
        return cls(**{**IMPROVED_REFINEMENT, **overrides})


#: Labels a grown entry can carry (``RefineConfig.label``).
REFINE_LABELS = ("self", "teacher", "hindsight")
#: ``era refine --mode``: the paper's algorithm, or ours.
REFINE_MODES = ("paper", "improved")
#: ``era demo``: episodes of improved refinement after pretraining (the README's deployed ERA-100).
DEMO_REFINE_EPISODES = 100
#: The fields the two modes differ in (every other one is shared).
REFINE_LEVERS = ("label", "relabel", "teacher", "oracle", "min_growth_speed", "min_growth_progress", "stall_steps",
                 "stall_progress", "stall_factor", "reliability_gate")
#: ``RefineConfig.improved()``: hindsight labels from the sensing-limited oracle for the decisions
#: whose window was unsafe; no hover or no-progress entries; stalls cost reliability; candidates
#: below reliability 0.05 (one collision, or five warnings) are gated out. Chosen by design (README,
#: "Online refinement"), not by the benchmark.
IMPROVED_REFINEMENT: dict[str, Any] = {
    "label": "hindsight", "min_growth_speed": 0.5, "min_growth_progress": 0.05, "stall_steps": 40,
    "reliability_gate": 0.05,
}


def refine_mode(mode: str, **overrides: Any) -> RefineConfig:
    """The ``paper`` or ``improved`` refinement config, with ``overrides`` on top."""
    if mode not in REFINE_MODES:
        raise ConfigError("mode", mode, f"one of {', '.join(REFINE_MODES)}")
    return RefineConfig.improved(**overrides) if mode == "improved" else RefineConfig.paper(**overrides)


#: ``era ablate``'s rows: the paper's refinement, each lever of issue #15 alone on top of it, our
#: ``improved`` mode (its refinement levers together) and ``all`` (with the covering oracle data
#: and the coverage fallback too). ``era.ablation.VARIANTS`` says what each one changes.
ABLATION_ROWS = ("paper", "data-vpf", "data-oracle", "progress", "reliability", "teacher", "hindsight", "fallback",
                 "improved", "all")
#: The ablation's default benchmark seed: the powered protocol's (no training stage uses it).
ABLATION_SEED = 1_000_003


@dataclass(frozen=True)
class AblationConfig:
    """``era ablate``: each refinement lever alone and together, on the powered protocol (issue #15)."""

    rows: tuple[str, ...] = ABLATION_ROWS
    """The variants to build, refine and benchmark (``ABLATION_ROWS``; ERA-0 of each source comes too)."""
    refine: RefineConfig = field(default_factory=lambda: RefineConfig(episodes=100, save_every=100))
    """The paper-mode refinement every variant starts from (its budget and seed); a row changes its levers."""
    dataset: DatasetConfig = field(default_factory=lambda: DatasetConfig())
    """The covering data sets (their ``teacher`` is the row's); pretrained as the source checkpoint was."""
    paper_dataset: DatasetConfig = field(default_factory=lambda: DatasetConfig.paper())
    """The ``paper`` row's data: the paper's gentle expert set, pretrained as the source checkpoint was."""
    given_data: str | None = "vpf"
    """The data the given checkpoint was built from (``vpf``: the default covering set, as ``era demo``
    and ``era pretrain`` build it; ``paper``, ``oracle``, or None: none of these): a row on that data
    starts from the given checkpoint itself."""
    bench: BenchConfig = field(default_factory=lambda: BenchConfig(episodes=100, seed=ABLATION_SEED))
    """The powered protocol: at least 100 episodes per block (tests: fewer) on a seed no training uses."""
    references: tuple[str, ...] = ("vpf", "oracle")
    """Methods benchmarked beside the variants: the VPF teacher and the privileged ceiling."""

    def __post_init__(self) -> None:
        if not (isinstance(self.rows, tuple) and self.rows and all(r in ABLATION_ROWS for r in self.rows)):
            raise ConfigError("rows", self.rows, f"a non-empty tuple among {', '.join(ABLATION_ROWS)}")
        if len(set(self.rows)) != len(self.rows):
            raise ConfigError("rows", self.rows, "distinct rows")
        if self.given_data not in (None, "paper", "vpf", "oracle"):
            raise ConfigError("given_data", self.given_data, "paper, vpf, oracle or None")
        if not isinstance(self.references, tuple) or "vpf" not in self.references:
            raise ConfigError("references", self.references, "a tuple of method names holding 'vpf'")
        for name, seed in (("refine.seed", self.refine.seed), ("dataset.seed", self.dataset.seed)):
            if self.bench.seed == seed:
                raise ConfigError("bench.seed", self.bench.seed, f"a seed no training stage uses ({name} is {seed})")


@dataclass(frozen=True)
class BCConfig:
    """BC training settings."""

    nearest: int = 8
    """Events in the fixed-width observation."""
    goal_range: float | None = 10.0
    """Goal offsets in the observation are shortened to this length (m); None keeps them raw."""
    hidden: tuple[int, ...] = (256, 256)
    epochs: int = 30
    batch_size: int = 512
    lr: float = 1e-3
    holdout: float = 0.1
    seed: int = 0
    threads: int = 2
    fraction: float = 1.0
    """Share of the expert episodes used (the paper's 25 % / 50 % rows)."""

    def __post_init__(self) -> None:
        _integer(self, 1, "nearest", "epochs", "batch_size", "threads")
        _integer(self, 0, "seed")
        _positive(self, "lr")
        if not (0.0 < self.fraction <= 1.0):
            raise ConfigError("fraction", self.fraction, "a value in (0, 1]")
        if not (0.0 < self.holdout < 1.0):
            raise ConfigError("holdout", self.holdout, "a fraction in (0, 1)")



#: ~1 hour on 2 cores at the throughput measured here (see README).
DEFAULT_PPO_TIMESTEPS = 2_500_000


@dataclass(frozen=True)
class PPOConfig:
    timesteps: int = DEFAULT_PPO_TIMESTEPS
    n_envs: int = 4
    nearest: int = 8
    goal_range: float | None = 10.0
    max_steps: int = 1000
    """Episode length in training."""
    n_steps: int = 1024
    batch_size: int = 256
    n_epochs: int = 10
    lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    ent_coef: float = 0.0
    hidden: tuple[int, ...] = (256, 256)
    eval_every: int = 100_000
    eval_episodes: int = 5
    checkpoint_every: int = 250_000
    seed: int = 0

    def __post_init__(self) -> None:
        _integer(self, 1, "timesteps", "n_envs", "nearest", "max_steps", "n_steps", "batch_size", "n_epochs",
                 "eval_every", "eval_episodes", "checkpoint_every")
        _integer(self, 0, "seed")
        _positive(self, "lr", "gamma", "gae_lambda")
        if self.ent_coef < 0:
            raise ConfigError("ent_coef", self.ent_coef, "a number >= 0")



@dataclass(frozen=True)
class OracleConfig:
    """The privileged ``oracle`` planner: the ceiling of every table, never deployable (DESIGN §6).

    Every decision it predicts, for each candidate velocity command held over the horizon, the
    ego's tracking under the acceleration limit and every intruder's true motion, and flies the
    cheapest. The weights say what a learner imitating it would trade: a predicted collision step
    outweighs any number of warning steps in practice, a warning step outweighs metres of progress.
    """

    horizon: float = 1.5
    """Prediction horizon (s)."""
    check_every: int = 1
    """Predicted states are checked every this many physics steps (1: exactly the world's steps)."""
    elevations_deg: tuple[float, ...] = (0.0, 20.0, -20.0, 45.0, -45.0, 90.0, -90.0)
    """Rings of candidate directions at these elevations (deg), in the goal's heading frame ..."""
    ring_sizes: tuple[int, ...] = (24, 16, 16, 12, 12, 1, 1)
    """... with this many evenly spaced directions each (82 by default)."""
    speeds: tuple[float, ...] = (1.5, 3.0, 5.0)
    """Candidate speeds along every direction (m/s); the nominal velocity, the current velocity
    and a brake (zero) are always candidates too."""
    collision_cost: float = 1000.0
    """Per predicted collision step (the surfaces overlap)."""
    collision_depth_cost: float = 1000.0
    """Per metre of predicted overlap, per step (ranks the candidates when every one collides)."""
    warning_cost: float = 10.0
    """Per predicted warning step (surface distance below the world's warning distance)."""
    warning_depth_cost: float = 10.0
    """Per metre inside the warning distance, per step."""
    discount: float = 0.5
    """A predicted step ``t`` seconds ahead weighs ``discount ** t`` (later steps can still be replanned)."""
    progress_cost: float = 1.0
    """Per metre of goal distance left at the end of the horizon."""
    nominal_cost: float = 0.5
    """Per m/s between the command and the nominal velocity. Below ``progress_cost · horizon`` (the
    default) it flies ``v_max`` toward the goal in free space; above, the nominal 3 m/s (residual 0:
    what a teacher for DESIGN §3's residual actions wants)."""
    smoothness_cost: float = 0.0
    """Per m/s between the command and the previous one."""
    margin: float = 0.0
    """Predicted surface distances are reduced by this before scoring (m). The prediction is exact,
    so 0 lets it skim bodies by millimetres; a teacher may want a margin."""
    sensing_radius: float | None = None
    """Only intruders whose centre is closer than this at decision time are planned against (m);
    None sees every intruder (the ceiling). The event trigger's 5 m makes it a teacher."""
    nominal: NominalConfig = field(default_factory=NominalConfig)
    """The goal-directed base velocity (the VPF's)."""

    def __post_init__(self) -> None:
        _positive(self, "horizon")
        _integer(self, 1, "check_every")
        _non_negative(self, "collision_cost", "collision_depth_cost", "warning_cost", "warning_depth_cost",
                      "progress_cost", "nominal_cost", "smoothness_cost", "margin")
        if not (isinstance(self.discount, (int, float)) and 0.0 < self.discount <= 1.0):
            raise ConfigError("discount", self.discount, "a number in (0, 1]")
        e, r = self.elevations_deg, self.ring_sizes
        if not (isinstance(e, tuple) and e and all(isinstance(v, (int, float)) and -90 <= v <= 90 for v in e)):
            raise ConfigError("elevations_deg", e, "a non-empty tuple of angles in [-90, 90]")
        if not (isinstance(r, tuple) and len(r) == len(e)
                and all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in r)):
            raise ConfigError("ring_sizes", r, f"{len(e)} integers >= 1, one per elevation")
        v = self.speeds
        if not (isinstance(v, tuple) and v and all(isinstance(x, (int, float)) and math.isfinite(x) and x > 0
                                                   for x in v)):
            raise ConfigError("speeds", v, "a non-empty tuple of speeds > 0")
        if self.sensing_radius is not None:
            _positive(self, "sensing_radius")


@dataclass(frozen=True)
class MPCConfig:
    horizon_steps: int = 20
    dt: float = 0.05
    max_obstacles: int = 8
    """The nearest this many events enter the OCP."""
    margin: float = 0.3
    """Extra clearance (m) on top of the two radii."""
    w_pos: float = 1.0
    w_vel: float = 2.0
    w_acc: float = 0.02
    slack_l1: float = 100.0
    slack_l2: float = 1000.0
    v_max: float = 5.0
    a_max: float = 10.0
    ego_radius: float = 0.25
    intruder_radius: tuple[float, float, float] = (0.30, 0.15, 0.30)


@dataclass(frozen=True)
class ReproduceConfig:
    """``era reproduce``: every stage's budget. The profiles below fill it in; ``full`` is the
    paper's protocol (§III), ``quick`` a ≤ 20-minute run, ``tiny`` what the test suite runs."""

    profile: str = "full"
    dataset: DatasetConfig = field(default_factory=DatasetConfig.paper)
    """The paper's expert set (``DatasetConfig.paper()``): this pipeline reproduces the paper."""
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    """The main refinement run; it checkpoints every ``save_every`` episodes (paper: Ep. 0 … 700)."""
    ablation_episodes: int = 100
    """The checkpoint the ablations, the data-fraction runs and the figures use (paper: Ep. 100)."""
    fractions: tuple[float, ...] = (0.25, 0.5)
    """Expert-data fractions for "ERA x %" against "BC-IL x %"."""
    bc: BCConfig = field(default_factory=BCConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    bench: BenchConfig = field(default_factory=BenchConfig)
    """The paper's protocol (10 episodes per block): Table II as the paper ran it."""
    powered: BenchConfig | None = None
    """The powered protocol that decides the findings: at least 100 episodes per block on a seed
    no training stage uses (None: this profile has none, and the findings read ``bench``)."""
    validation_max_steps: int = 2000
    latency_batches: tuple[int, ...] = (1, 256)
    latency_iterations: int = 200
    latency_warmup: int = 30
    latency_precisions: tuple[str, ...] = ("float32",)
    """Precisions Table IV measures (``era.bench.latency.PRECISIONS``; float16 is gone: this CPU emulates it)."""
    scale_sizes: tuple[int, ...] = (100_000, 300_000, 1_000_000)
    scale_backends: tuple[str, ...] = ("exact", "hnsw", "ivf")
    robustness: RobustnessConfig | None = None
    """The robustness experiment (fork blocks, imperfect perception, quadrotor dynamics; None: skipped)."""
    ablation: AblationConfig | None = None
    """The refinement ablation of issue #15 (``era ablate``) from this run's ERA-0, which is the
    ``paper`` row's source (``given_data = "paper"``, ``paper_dataset`` = ``dataset``; None: skipped)."""

    def __post_init__(self) -> None:
        _integer(self, 1, "ablation_episodes", "validation_max_steps", "latency_iterations")
        if self.ablation is not None and (self.ablation.given_data != "paper"
                                          or self.ablation.paper_dataset != self.dataset):
            raise ConfigError("ablation", self.ablation.given_data,
                              "an ablation whose given data is this run's: given_data 'paper', paper_dataset = dataset")
        _integer(self, 0, "latency_warmup")
        r = self.refine
        if self.ablation_episodes > r.episodes or self.ablation_episodes % r.save_every:
            raise ConfigError("ablation_episodes", self.ablation_episodes,
                              f"a checkpoint of the main run (a multiple of save_every = {r.save_every}, "
                              f"at most {r.episodes})")
        if not all(isinstance(f, float) and 0 < f < 1 for f in self.fractions):
            raise ConfigError("fractions", self.fractions, "fractions in (0, 1)")
        for b in self.latency_batches:
            if not (isinstance(b, int) and b >= 1):
                raise ConfigError("latency_batches", self.latency_batches, "positive batch sizes")
        for k in self.scale_backends:
            if k not in INDEX_KINDS:
                raise ConfigError("scale_backends", k, f"one of {', '.join(INDEX_KINDS)}")
        if self.powered is not None:
            training = {"dataset.seed": self.dataset.seed, "refine.seed": self.refine.seed, "ppo.seed": self.ppo.seed,
                        "bench.seed": self.bench.seed}
            for name, seed in training.items():
                if self.powered.seed == seed:
                    raise ConfigError("powered.seed", self.powered.seed, f"a seed no training stage uses ({name} is {seed})")


#: The powered protocol of ``era reproduce --profile full``: episodes per block, and a base seed
#: that no training stage (data set, refinement, PPO) and not the paper's 10-episode table uses.
POWERED_EPISODES, POWERED_SEED = 100, 1_000_003


def reproduce_profile(name: str) -> ReproduceConfig:
    """The named ``era reproduce`` profile: ``full``, ``quick`` or ``tiny``."""
    if name == "full":
        powered = BenchConfig(episodes=POWERED_EPISODES, seed=POWERED_SEED)
        return ReproduceConfig(powered=powered, robustness=RobustnessConfig(),
                               ablation=AblationConfig(given_data="paper", bench=powered))
    if name == "quick":  # the paper's data and pretraining; shorter refinement, fewer and shorter runs
        return ReproduceConfig(
            profile="quick", refine=RefineConfig(episodes=100, save_every=50), ablation_episodes=50,
            ppo=PPOConfig(timesteps=50_000, eval_every=25_000, checkpoint_every=25_000),
            bench=BenchConfig(episodes=5), scale_sizes=(100_000,))
    if name == "tiny":
        return ReproduceConfig(
            profile="tiny", dataset=DatasetConfig.paper(episodes=4, seed=2),
            pretrain=PretrainConfig(epochs=2, hidden=32, latent_dim=16, batch_size=128),
            refine=RefineConfig(episodes=2, save_every=1, max_steps=60), ablation_episodes=1,
            bc=BCConfig(epochs=2, hidden=(32,)),
            ppo=PPOConfig(timesteps=256, n_envs=2, n_steps=128, batch_size=64, n_epochs=1, hidden=(16,),
                          eval_every=256, eval_episodes=1, checkpoint_every=256, max_steps=60),
            bench=BenchConfig(episodes=1, max_steps=60), powered=BenchConfig(episodes=2, max_steps=60, seed=POWERED_SEED),
            validation_max_steps=60,
            latency_batches=(1, 4), latency_iterations=5, latency_warmup=1, latency_precisions=("float32",),
            scale_sizes=(3000,), scale_backends=("exact", "hnsw"),
            ablation=AblationConfig(rows=("paper", "data-oracle"), given_data="paper",
                                    refine=RefineConfig(episodes=1, save_every=1, max_steps=40),
                                    dataset=DatasetConfig(episodes=2, max_steps=40, mix_expert_share=0.5),
                                    paper_dataset=DatasetConfig.paper(episodes=4, seed=2),
                                    bench=BenchConfig(episodes=1, max_steps=40, seed=POWERED_SEED,
                                                      bootstrap_resamples=200)))
    raise ConfigError("profile", name, "one of full, quick, tiny")


REPRODUCE_PROFILES = ("quick", "full", "tiny")


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config as plain JSON-ready data (tuples become lists)."""
    return asdict(cfg)


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Rebuild a (nested) config written by :func:`to_dict`; unknown keys are refused."""
    if not isinstance(data, dict):
        raise ConfigError(cls.__name__, data, "a mapping of fields")
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known:
            raise ConfigError(f"{cls.__name__}.{key}", value, f"one of the fields {', '.join(known)}")
        default = getattr(cls(), key) if _has_all_defaults(cls) else None
        optional = _optional_config(known[key]) if default is None and isinstance(value, dict) else None
        if hasattr(default, "__dataclass_fields__") or optional is not None:
            kwargs[key] = from_dict(optional or type(default), value)
        elif isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)


def _optional_config(f: Any) -> type | None:
    """The config class of a field annotated ``SomeConfig | None`` (None for any other field)."""
    names = [t.strip() for t in str(f.type).split("|")]
    cls = globals().get(names[0]) if len(names) == 2 and names[1] == "None" else None
    return cls if hasattr(cls, "__dataclass_fields__") else None


def _has_all_defaults(cls: type) -> bool:
    try:
        cls()
    except TypeError:
        return False
    return True


__all__ = [
    "BCConfig", "DEFAULT_PPO_TIMESTEPS", "MPCConfig", "PPOConfig", "ERAConfig", "INDEX_KINDS", "IndexConfig",
    "PretrainConfig", "RefineConfig", "BIRD", "COLLISION", "DRONE", "ENCOUNTER_MODES", "EVENT_DIM", "INTRUDER_CAP",
    "INTRUDER_TYPES", "OracleConfig", "GROUND", "CEILING", "SURFACE_TYPES", "EVENT_TYPES", "GROUND_GAIN",
    "DYNAMICS", "GRAVITY", "QuadrotorConfig", "RobustnessConfig", "FORK_BLOCKS", "ForkConfig", "PerceptionConfig",
    "PERCEPTION_PRESETS", "PROFILES", "SAFE", "STATIC", "WARNING", "BenchConfig", "CurriculumConfig", "DatasetConfig",
    "EventConfig", "ExpertSpawnerConfig", "FailsafeConfig", "FallbackConfig", "DATASET_SPAWNERS", "DATASET_TEACHERS",
    "DATASET_RULES", "GoalSamplingConfig", "NominalConfig", "RewardConfig",
    "VPFConfig", "WorldConfig", "from_dict", "replace", "to_dict", "REFINE_LABELS", "REFINE_MODES", "REFINE_LEVERS",
    "IMPROVED_REFINEMENT", "refine_mode", "ABLATION_ROWS", "ABLATION_SEED", "AblationConfig",
]
