"""The tracker's settings, every default in one place."""

from __future__ import annotations

from dataclasses import dataclass

from era.config import require_integer, require_non_negative
from era.errors import ConfigError
from era.world.config import PerceptionConfig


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
