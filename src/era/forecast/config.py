"""The forecast stage's settings, every default in one place: the search the oracle, the planner and
ERA's verification fly (:class:`SearchConfig`), and the tracker (:class:`TrackerConfig`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from era.config import require_integer, require_non_negative, require_positive
from era.errors import ConfigError
from era.world.config import NominalConfig, PerceptionConfig


@dataclass(frozen=True)
class SearchConfig:
    """The forecast's search: each candidate velocity command held over the horizon, its predicted
    clearances scored, the cheapest flown (:mod:`era.forecast.search`).

    The privileged oracle flies it on the world's truth (:class:`era.controllers.config.OracleConfig`
    adds its sensing radius), the deployable planner and ERA's verification on the event list. The
    weights say what a learner imitating it would trade: a predicted collision step outweighs any
    number of warning steps in practice, a warning step outweighs metres of progress.
    """

    #: Fields that configs written before the search had a config of its own may carry, read and
    #: dropped (:func:`era.config.from_dict`): the oracle's sensing radius, which no search reads.
    RETIRED_FIELDS: ClassVar[tuple[str, ...]] = ("sensing_radius",)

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
    what a teacher for residual actions wants)."""
    smoothness_cost: float = 0.0
    """Per m/s between the command and the previous one."""
    margin: float = 0.0
    """Predicted surface distances are reduced by this before scoring (m). The prediction is exact,
    so 0 lets it skim bodies by millimetres; a teacher may want a margin."""
    nominal: NominalConfig = field(default_factory=NominalConfig)
    """The goal-directed base velocity (the VPF's)."""

    def __post_init__(self) -> None:
        require_positive(self, "horizon")
        require_integer(self, 1, "check_every")
        require_non_negative(self, "collision_cost", "collision_depth_cost", "warning_cost", "warning_depth_cost",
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

#: The motion models a track may fly, in the order of their codes (:mod:`era.forecast.motion`).
MODELS = ("cv", "sway", "turn", "pursuit")


@dataclass(frozen=True)
class TrackerConfig:
    """How :class:`era.forecast.tracker.Tracker` associates, filters, keeps and drops tracks.

    The measurement noise and the latency describe the sensor; a deployed tracker knows them, so
    :meth:`for_sensor` sets them from a perception model (``era bench --perception`` does).
    """

    gate: float = 0.6
    """Association gate (m): the least distance between a track's predicted position and a detection
    that may still be the same body; it widens with the uncertainty (``gate_sigmas``)."""
    gate_sigmas: float = 3.5
    """The gate is at least this many standard deviations of the predicted position plus the measurement."""
    max_tracks: int = 32
    """Track slots per environment; a detection that finds every slot taken is left untracked (listed as seen)."""
    confirm_hits: int = 2
    """Detections a track needs before it may coast on missed steps (a phantom is one detection)."""
    coast_steps: int = 20
    """Missed steps a confirmed track survives, coasting on its motion model; then it is deleted."""
    radius_growth: float = 0.05
    """Uncertainty radius added per missed step (m): what a coasting track's forecast subtracts from clearance."""
    acceleration_noise: float = 8.0
    """Process noise: std of the white acceleration the constant-velocity model allows (m/s²)."""
    position_noise: float = 0.02
    """The sensor's position noise std at zero range (m)."""
    position_noise_per_m: float = 0.0
    """Its growth per metre of range (m/m)."""
    velocity_noise: float = 0.05
    """The sensor's velocity noise std at zero range (m/s)."""
    velocity_noise_per_m: float = 0.0
    """Its growth per metre of range ((m/s)/m)."""
    latency: int = 0
    """The sensor's latency (steps): each detection is advanced this many steps along its own velocity."""
    remember_ground: bool = True
    """List the ground where it was last seen (dead-reckoned) while its event is not listed, and far below
    (out of every forecast's reach) before it was ever seen; off, the planes are only what the list says."""

    def __post_init__(self) -> None:
        require_non_negative(self, "gate", "gate_sigmas", "radius_growth", "acceleration_noise", "position_noise",
                             "position_noise_per_m", "velocity_noise", "velocity_noise_per_m")
        require_integer(self, 1, "max_tracks", "confirm_hits")
        require_integer(self, 0, "coast_steps", "latency")
        for name in ("position_noise", "velocity_noise"):  # the filter divides by the measurement's spread
            if getattr(self, name) <= 0:
                raise ConfigError(name, getattr(self, name), "a noise std > 0 (a sensor without noise cannot be filtered)")

    @classmethod
    def for_sensor(cls, perception: PerceptionConfig | None, **overrides) -> "TrackerConfig":
        """The tracker for a perception model's sensor: its noise and latency (the defaults where it is clean)."""
        base = cls()
        if perception is None or perception.clean:
            return cls(**overrides)
        noise = {"position_noise": max(perception.position_noise, base.position_noise),
                 "position_noise_per_m": perception.position_noise_per_m,
                 "velocity_noise": max(perception.velocity_noise, base.velocity_noise),
                 "velocity_noise_per_m": perception.velocity_noise_per_m, "latency": perception.latency}
        return cls(**{**noise, **overrides})


@dataclass(frozen=True)
class MotionConfig:
    """How :class:`era.forecast.motion.MotionModels` fits, chooses and trusts each track's motion model.

    The sway band is a prior on what sways (a bird's wingbeat-driven oscillation), not the world's
    truth: the grid spans it with room on both sides.
    """

    models: tuple[str, ...] = ("cv", "sway", "turn", "pursuit")
    """The models a track may fly (``cv`` always; ``sway``: base velocity plus a sinusoid; ``turn``:
    a coordinated turn with a speed change; ``pursuit``: a turn toward the ego at a fitted largest rate)."""
    history: int = 40
    """Detections a track keeps (2 s at the world's 20 Hz): the sway fit's window."""
    holdout: int = 4
    """The last this many detections score each model fitted on the ones before."""
    min_samples: int = 8
    """Detections a track needs, beside the held-out ones, before a model is fitted (younger: ``cv``)."""
    turn_window: int = 12
    """The turn is fitted on at most this many latest detections (a manoeuvre's segments are short)."""
    improvement: float = 0.5
    """A richer model replaces a simpler one where its held-out error is below this times the simpler's."""
    noise_floor: float = 0.05
    """Held-out velocity errors below this (m/s, rms per axis) are noise: no richer model is chosen."""
    uncertainty_sigmas: float = 1.0
    """The forecast's uncertainty radius grows by this times the chosen model's held-out rms velocity error,
    per second ahead (0: no growth from the fit)."""
    young_growth: float = 0.3
    """A track too young to fit grows its radius by this (m per second ahead)."""
    sway_hz: tuple[float, float] = (0.25, 1.1)
    """The band of sway frequencies searched (Hz) ..."""
    sway_grid: int = 18
    """... on this many evenly spaced frequencies."""
    min_turn_speed: float = 0.5
    """A body slower than this (m/s) has no heading to turn: no turn or pursuit model."""
    refit_every: int = 3
    """A track's model is chosen and fitted anew every this many detections (a young track's every one);
    in between it flies on from its last fit, as a coasting track does."""

    def __post_init__(self) -> None:
        m = self.models
        if not (isinstance(m, tuple) and "cv" in m and all(x in MODELS for x in m) and len(set(m)) == len(m)):
            raise ConfigError("models", m, f"a tuple of distinct names from {MODELS}, 'cv' among them")
        require_integer(self, 1, "holdout", "sway_grid", "refit_every")
        require_integer(self, 3, "min_samples", "turn_window")
        require_integer(self, 2, "history")
        if self.history < self.min_samples + self.holdout:
            raise ConfigError("history", self.history, f"at least min_samples + holdout = {self.min_samples + self.holdout}")
        require_non_negative(self, "noise_floor", "uncertainty_sigmas", "young_growth", "min_turn_speed")
        if not (isinstance(self.improvement, (int, float)) and 0.0 < self.improvement <= 1.0):
            raise ConfigError("improvement", self.improvement, "a number in (0, 1]")
        lo, hi = self.sway_hz if isinstance(self.sway_hz, tuple) and len(self.sway_hz) == 2 else (None, None)
        if not (isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and 0.0 < lo <= hi):
            raise ConfigError("sway_hz", self.sway_hz, "(low, high) frequencies with 0 < low <= high (Hz)")


@dataclass(frozen=True)
class WorldModelConfig:
    """What :class:`era.forecast.world_model.WorldModel` keeps: tracks, their motion models, their uncertainty."""

    tracker: TrackerConfig = TrackerConfig()
    """Association, filtering and life rules, and the sensor's noise and latency."""
    tracks: bool = True
    """Forecast the tracks; off, the raw list (with the ground where it is remembered, if the tracker remembers it)."""
    motion: MotionConfig | None = MotionConfig()
    """Each track's motion model; None: every track at its filtered velocity."""
    uncertainty: bool = True
    """Subtract each row's uncertainty radius (a coasting track's, and the model's growth over the horizon)
    from the clearance the forecast scores."""

    def __post_init__(self) -> None:
        if not isinstance(self.tracker, TrackerConfig):
            raise ConfigError("tracker", self.tracker, "a TrackerConfig")
        if self.motion is not None and not isinstance(self.motion, MotionConfig):
            raise ConfigError("motion", self.motion, "a MotionConfig or None")


#: The forecast ladder, from the raw list's (``cv``) to the whole world model (``tracked``): each rung
#: adds one thing to the one before (:func:`forecast_config`).
FORECASTS = ("cv", "ground", "tracks", "sway", "turn", "tracked")


def forecast_config(name: str, perception: PerceptionConfig | None = None) -> WorldModelConfig | None:
    """The world model of a rung of :data:`FORECASTS` for a sensor (None for ``cv``: the raw list, no world model):
    ``ground`` the raw list with the ground remembered, ``tracks`` the tracks at constant velocity, ``sway`` and
    ``turn`` their motion models added in turn (``turn``: both turning models, ``turn`` and ``pursuit``),
    ``tracked`` the uncertainty radius too."""
    if name not in FORECASTS:
        raise ConfigError("forecast", name, f"one of {FORECASTS}")
    if name == "cv":
        return None
    tracker = TrackerConfig.for_sensor(perception)
    motion = {"ground": None, "tracks": None, "sway": MotionConfig(models=("cv", "sway"))}.get(name, MotionConfig())
    return WorldModelConfig(tracker, tracks=name != "ground", motion=motion, uncertainty=name == "tracked")
