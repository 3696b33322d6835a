"""The controllers' configs: fail-safe wrapper, privileged oracle planner, acados MPC, MPPI. The VPF teacher's
is :class:`era.world.config.VPFConfig` (retrieval's coverage fallback flies it too); the search's,
:class:`era.forecast.config.SearchConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from era.config import require_integer, require_non_negative, require_positive
from era.errors import ConfigError
from era.forecast.config import SearchConfig
from era.world.config import VPFConfig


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
class OracleConfig(SearchConfig):
    """The privileged ``oracle`` planner: the ceiling of every table, never deployable.

    Every decision it predicts, for each candidate velocity command held over the horizon, the
    ego's tracking under the acceleration limit and every intruder's true motion, and flies the
    cheapest: the search of its :class:`~era.forecast.config.SearchConfig` fields, on the world's
    truth. A subclass, so that the oracle's configs read and write as they did before the search
    had a config of its own.
    """

    sensing_radius: float | None = None
    """Only intruders whose centre is closer than this at decision time are planned against (m);
    None sees every intruder (the ceiling). The event trigger's 5 m makes it a teacher."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.sensing_radius is not None:
            require_positive(self, "sensing_radius")

    @property
    def search(self) -> SearchConfig:
        """The search alone, without the oracle's sensing radius (what the planner flies on these settings)."""
        return SearchConfig(**{f.name: getattr(self, f.name) for f in fields(SearchConfig)})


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


@dataclass(frozen=True)
class MPPIConfig:
    """The ``mppi`` controller's own parameters (``era.controllers.mppi``): pytorch-mppi's sampling on the
    world model's forecast, its cost the planner's (``cost``); the step, limits and radii come from the
    injected :class:`~era.world.config.WorldConfig`."""

    num_samples: int = 256
    """Sampled command sequences per environment and decision (pytorch-mppi's K; its default 100 collided more
    on training seeds: ``era.controllers.mppi`` says how this was chosen)."""
    horizon: float = SearchConfig.horizon
    """How far ahead each sequence is rolled out (s): the planner's forecast horizon, one command per physics
    step (30 steps of 0.05 s)."""
    lambda_: float = 1.0
    """The temperature of the path-integral weights (pytorch-mppi's default): samples costing this much more
    than the best weigh ``1/e`` of it (cost units: one is a metre of goal distance left)."""
    noise_sigma: float = 2.0
    """Std of the sampling noise on every axis of every step's velocity command (m/s; pytorch-mppi has no default:
    chosen on training seeds)."""
    threads: int = 1
    """torch's intra-op threads inside ``act`` (set and restored each call): one, so that the benchmark's
    worker processes do not compete for cores."""
    cost: SearchConfig = field(default_factory=SearchConfig)
    """The planner's cost: its collision, warning, progress and nominal weights, discount, margin and nominal
    velocity (its candidate pattern, ``check_every`` and ``smoothness_cost`` are not read)."""

    def __post_init__(self) -> None:
        require_integer(self, 1, "num_samples", "threads")
        require_positive(self, "horizon", "lambda_", "noise_sigma")
        if type(self.cost) is not SearchConfig:
            raise ConfigError("cost", self.cost, "a SearchConfig")
