"""The controllers' configs: VPF teacher, fail-safe wrapper, privileged oracle planner, acados MPC.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from era.config import require_integer, require_non_negative, require_positive
from era.errors import ConfigError
from era.world.config import SENSING_RADIUS, NominalConfig, WorldConfig

#: Default VPF ground repulsion gain (m^3/s): ``4/h^2`` is 1.8 m/s up at the 1.5 m start altitude,
#: 16 m/s (clipped to v_max) at 0.5 m. Chosen by measurement (docs/definitions.md): on medium
#: benchmark episodes the ego's bottom was below z = 0 on 0.6-0.9 % of steps (gain 1: 1.8 %, the
#: paper's field without ground repulsion: 72 %), and a 40 m flight at 1.5 m with no intruder
#: peaks at 3.6 m (gain 1: 2.5 m, gain 6: 4.0 m) and takes 263 steps (258 without ground repulsion).
GROUND_GAIN = 4.0


@dataclass(frozen=True)
class VPFConfig:
    """The virtual-potential-field teacher (the authors' gains)."""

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
    v_max: float = WorldConfig().v_max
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
class FailsafeConfig:
    """The flight-loop failsafe around a controller (``era.controllers.failsafe.Failsafe``)."""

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
        require_positive(self, "max_age_s")
        require_non_negative(self, "last_good_max_age_s", "speed_tolerance")
        if not isinstance(self.teacher, VPFConfig):
            raise ConfigError("teacher", self.teacher, "a VPFConfig")


@dataclass(frozen=True)
class OracleConfig:
    """The privileged ``oracle`` planner: the ceiling of every table, never deployable.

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
    what a teacher for residual actions wants)."""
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
        if self.sensing_radius is not None:
            require_positive(self, "sensing_radius")


@dataclass(frozen=True)
class MPCConfig:
    """The acados MPC baseline's own parameters; the step, speed and acceleration limits and the radii
    come from the injected :class:`~era.world.config.WorldConfig` (``MPCController(config, world)``)."""

    horizon_steps: int = 20
    """Shooting intervals of one world step each (20 x 0.05 s: 1 s)."""
    max_obstacles: int = 8
    """The nearest this many events enter the OCP."""
    margin: float = 0.3
    """Extra clearance (m) on top of the two radii."""
    w_pos: float = 1.0
    """Weight of the position error against the nominal flight."""
    w_vel: float = 2.0
    """Weight of the velocity error against the nominal velocity."""
    w_acc: float = 0.02
    """Weight of the control effort (the acceleration)."""
    slack_l1: float = 100.0
    """L1 penalty on the soft constraints' slacks."""
    slack_l2: float = 1000.0
    """L2 penalty on the soft constraints' slacks."""

    def __post_init__(self) -> None:
        require_integer(self, 1, "horizon_steps")
        require_integer(self, 0, "max_obstacles")
        require_non_negative(self, "margin", "w_pos", "w_vel", "w_acc", "slack_l1", "slack_l2")
