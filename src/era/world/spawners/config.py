"""The spawner families' configs: the expert demonstrations, the adversarial curriculum and its
profiles, the dilemma (fork) encounters. Plain data, so that stage configs can nest them without
importing a spawner."""

from __future__ import annotations

import math
from dataclasses import dataclass

from era.codes import INTRUDER_CAP
from era.config import (
    require_integer,
    require_non_negative,
    require_positive,
    require_probabilities,
    require_range,
)
from era.errors import ConfigError


@dataclass(frozen=True)
class ExpertSpawnerConfig:
    """Intruders for the expert demonstrations: few, ahead, intercepting."""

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
        require_range(self, "spawn_distance")
        require_range(self, "speed", positive=False)
        require_range(self, "bird_amplitude", positive=False)
        require_range(self, "bird_frequency", positive=False)
        require_probabilities(self, "type_probs", 3)
        require_positive(self, "despawn_distance")
        require_non_negative(self, "aim_noise", "pass_margin", "cone_deg")


#: Curriculum profiles: name -> (active intruders, default difficulty).
PROFILES: dict[str, tuple[int, float]] = {
    "easy": (6, 0.2),
    "medium": (10, 0.5),
    "hard": (16, 0.7),
    "extreme": (22, 0.9),
}


#: Names of the curriculum's encounter modes, by ``intr_mode`` code.
ENCOUNTER_MODES = ("collision-course", "near-miss", "crossing", "multi-conflict")


@dataclass(frozen=True)
class CurriculumConfig:
    """The adversarial curriculum spawner."""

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
        require_range(self, "speed")
        require_range(self, "bird_amplitude", positive=False)
        require_range(self, "bird_frequency", positive=False)
        require_probabilities(self, "mode_probs", 4)
        require_probabilities(self, "type_probs", 3)
        lo, hi = self.multi_size if isinstance(self.multi_size, tuple) and len(self.multi_size) == 2 else (0, -1)
        if not (isinstance(lo, int) and isinstance(hi, int) and 2 <= lo <= hi <= 5):
            raise ConfigError("multi_size", self.multi_size, "a pair of integers 2 <= low <= high <= 5")
        if not (0 <= self.jitter < 1):
            raise ConfigError("jitter", self.jitter, "a number in [0, 1)")
        require_positive(self, "nominal_speed", "spawn_interval", "max_age", "despawn_distance")
        require_non_negative(self, "frontal_yaw_deg", "pitch_deg", "min_spawn_distance")

    @property
    def active_count(self) -> int:
        return PROFILES[self.profile][0] if self.active is None else self.active

    @property
    def default_difficulty(self) -> float:
        return PROFILES[self.profile][1] if self.difficulty is None else float(self.difficulty)


@dataclass(frozen=True)
class ForkConfig:
    """The dilemma encounters of the ``fork`` / ``fork-dense`` blocks (``era.world.spawners.forks``)."""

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
        require_probabilities(self, "kind_probs", 4)
        require_range(self, "ttc")
        require_range(self, "speed")
        require_range(self, "opening")
        require_range(self, "pair_spacing")
        require_range(self, "crossing_yaw_deg", 0.0, 180.0)
        require_integer(self, 0, "wall_centre", "wall_outer")
        require_positive(self, "nominal_speed", "max_age")
        require_non_negative(self, "wall_spacing", "pass_margin", "gap", "first_delay", "min_goal_distance")
        if self.background not in PROFILES:
            raise ConfigError("background", self.background, f"one of {', '.join(PROFILES)}")


#: Shortest manoeuvre segment (s): longer than the oracle's 1.5 s horizon, so that a horizon holds at
#: most one switch, the one to the segment drawn in advance, and the privileged oracle predicts it exactly.
MIN_SEGMENT_S = 2.0


@dataclass(frozen=True)
class ManoeuvreConfig:
    """The ``manoeuvre`` and ``gust`` blocks (``era.world.spawners.manoeuvre``): the curriculum's
    encounters, whose drones (``manoeuvre``) or birds (``gust``) then turn and change speed at random
    times, within a turn-rate and an acceleration limit: a seeded, smooth random walk of their
    velocity, piecewise constant in yaw rate and speed change."""

    kind: str = "drone"
    """Which intruders manoeuvre: ``drone`` or ``bird`` (a bird that manoeuvres drops its sine)."""
    profile: str = "medium"
    """Curriculum profile whose encounter geometry and density the intruders are spawned on."""
    max_turn_rate_deg: float = 45.0
    """Largest yaw rate of a manoeuvring intruder's velocity (deg/s)."""
    max_accel: float = 2.0
    """Largest rate of change of its speed (m/s²)."""
    first_segment_s: tuple[float, float] = (0.5, 3.0)
    """How long a new intruder flies its encounter course straight before its first manoeuvre (s)."""
    segment_s: tuple[float, float] = (MIN_SEGMENT_S, 4.0)
    """Length of every later segment (s; each segment holds one yaw rate and one speed change)."""

    def __post_init__(self) -> None:
        if self.kind not in MANOEUVRE_KINDS:
            raise ConfigError("kind", self.kind, f"one of {', '.join(MANOEUVRE_KINDS)}")
        if self.profile not in PROFILES:
            raise ConfigError("profile", self.profile, f"one of {', '.join(PROFILES)}")
        require_positive(self, "max_turn_rate_deg", "max_accel")
        require_range(self, "first_segment_s")
        require_range(self, "segment_s")
        if self.segment_s[0] < MIN_SEGMENT_S:
            raise ConfigError("segment_s", self.segment_s, f"segments of at least {MIN_SEGMENT_S} s (the oracle's "
                              "horizon must hold at most one switch for it to predict the motion exactly)")


#: The intruder kinds a ManoeuvreConfig may steer.
MANOEUVRE_KINDS = ("drone", "bird")

#: Block name -> its default settings: ``manoeuvre`` steers the drones; ``gust`` the birds, harder
#: and sooner (an irregular swerve in place of their 0.8 m sine).
MANOEUVRE_BLOCKS: dict[str, ManoeuvreConfig] = {
    "manoeuvre": ManoeuvreConfig(),
    "gust": ManoeuvreConfig(kind="bird", max_turn_rate_deg=90.0, max_accel=1.0, first_segment_s=(0.2, 1.5),
                            segment_s=(MIN_SEGMENT_S, 3.0)),
}


@dataclass(frozen=True)
class PursuitConfig:
    """The ``pursuit`` block (``era.world.spawners.pursuit``): the curriculum's traffic, a few of whose
    drones chase the ego: each step they turn toward its position, within a turn-rate limit, at a
    speed below the ego's ``v_max`` (so a fleeing ego can keep its distance)."""

    profile: str = "medium"
    """Curriculum profile of the traffic the pursuers come from."""
    pursuers: int = 2
    """Pursuers per episode and environment, at most."""
    share: float = 0.3
    """Chance that a new drone becomes a pursuer while the episode has fewer than ``pursuers``."""
    speed_fraction: tuple[float, float] = (0.6, 0.9)
    """A pursuer's speed, as a fraction of the ego's ``v_max``."""
    max_turn_rate_deg: float = 45.0
    """Largest turn of a pursuer's velocity (deg/s)."""

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ConfigError("profile", self.profile, f"one of {', '.join(PROFILES)}")
        require_integer(self, 0, "pursuers")
        if not (0.0 < self.share <= 1.0):
            raise ConfigError("share", self.share, "a probability in (0, 1]")
        require_range(self, "speed_fraction", 0.0, 1.0)
        require_positive(self, "max_turn_rate_deg")


#: The blocks whose intruders do not fly straight (``manoeuvre``, ``gust``, ``pursuit``): data sets
#: may fly them (``DatasetConfig.spawner`` / ``profiles``), as they fly the curriculum's profiles.
BEHAVIOUR_BLOCKS: tuple[str, ...] = (*MANOEUVRE_BLOCKS, "pursuit")
