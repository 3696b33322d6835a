"""The online refinement's config (``era refine``): the curriculum, labels, growth, reliability, and the named modes."""

from __future__ import annotations

from dataclasses import MISSING, dataclass, field, fields
from typing import Any

from era.config import require_integer, require_non_negative
from era.controllers.config import OracleConfig
from era.errors import ConfigError
from era.forecast.config import FORECASTS
from era.world.config import EventConfig, GoalSamplingConfig, RewardConfig, VPFConfig, WorldConfig

#: Which entry a full bank gives up for a new one (``RefineConfig.replacement``).
REPLACEMENT_RULES = ("least-reliable", "fifo", "nearest")


@dataclass(frozen=True)
class RefineConfig:
    """Online refinement under the adversarial curriculum."""

    episodes: int = 700
    """Refinement episodes."""
    save_every: int = 100
    """Write a checkpoint RUN/epNNN every this many episodes."""
    seed: int = 0
    """Curriculum seed."""
    max_steps: int = 1000
    """Step limit per refinement episode."""
    recalibrate_every: int = 50
    """Recompute the coverage calibration of the growing bank every this many episodes (0: never), on its
    own cadence, so that how often a run writes checkpoints does not change what it flies."""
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
    """Bank capacity; a full bank replaces an entry by ``replacement`` (None: unbounded)."""
    replacement: str = "nearest"
    """Which entry a full bank gives up: ``nearest`` (the entry closest to the new one, the most redundant
    once it arrives; best in our comparison), ``least-reliable`` (lowest ρ, the oldest among equals) or
    ``fifo`` (the oldest)."""
    use_rphys: bool = True
    """Update Ψ from observed transitions (false: the paper's "w/o R_phys" ablation)."""
    label: str = "self"
    """The action a grown entry stores: ``self`` (ERA's own executed residual, the paper),
    ``teacher`` (the VPF teacher's residual at the visited state, DAgger) or ``hindsight`` (the residual
    of the sensing-limited oracle planner at the visited state, planned on the world's true state then)."""
    relabel: str = "unsafe"
    """With ``teacher`` / ``hindsight``: which settled engaged decisions get that label: ``unsafe`` (their
    H-step window held a warning or a collision; safe ones grow with ERA's own action) or ``all``."""
    teacher: VPFConfig = field(default_factory=VPFConfig)
    """The teacher of ``label = teacher``."""
    oracle: OracleConfig = field(default_factory=lambda: OracleConfig(sensing_radius=EventConfig().sensing_radius))
    """The planner of ``label = hindsight``: it sees only intruders within the event trigger's 5 m."""
    forecast: str = "cv"
    """The forecast the refined ERA's check flies: a rung of :data:`era.forecast.config.FORECASTS` (``cv``, the
    paper's: the raw event list; ``tracked``: the world model, as the deployed ERA flies)."""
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
    corrections: bool = False
    """Learning from corrections (with a verifying ERA, ``ERAConfig.verify``): every engaged decision whose
    proposal the forecast's check overrode adds a bank entry at once, its latent with the residual of the
    command that flew (provenance ``verified``, or ``searched`` when the wide search chose it) ..."""
    override_factor: float = 1.0
    """... and the entries that shaped the overridden proposal have their reliability multiplied by this
    (1: unchanged)."""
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
        require_integer(self, 0, "episodes", "seed", "blame_steps")
        require_integer(self, 1, "save_every", "max_steps", "psi_window", "ramp_steps", "recent_window")
        require_integer(self, 0, "recalibrate_every")
        if self.forecast not in FORECASTS:
            raise ConfigError("forecast", self.forecast, f"one of {', '.join(FORECASTS)}")
        require_integer(self, 2, "growth_horizon")
        if self.episodes and self.save_every > self.episodes:
            raise ConfigError("save_every", self.save_every, f"at most the run's {self.episodes} episodes")
        for name in ("warning_factor", "collision_factor", "rho_min"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v <= 1):
                raise ConfigError(name, v, "a number in (0, 1]")
        require_non_negative(self, "merge_distance2", "merge_action", "psi_ridge", "difficulty_base", "difficulty_gain",
                      "success_gain", "schedule_sharpness")
        if self.capacity is not None:
            require_integer(self, 1, "capacity")
        if self.replacement not in REPLACEMENT_RULES:
            raise ConfigError("replacement", self.replacement, f"one of {', '.join(REPLACEMENT_RULES)}")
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
        require_non_negative(self, "min_growth_speed", "stall_progress")
        if self.min_growth_progress is not None:
            require_non_negative(self, "min_growth_progress")
        require_integer(self, 0, "stall_steps")
        v = self.stall_factor
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v <= 1):
            raise ConfigError("stall_factor", v, "a number in (0, 1]")
        v = self.override_factor
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v <= 1):
            raise ConfigError("override_factor", v, "a number in (0, 1]")
        if not isinstance(self.corrections, bool):
            raise ConfigError("corrections", self.corrections, "true or false")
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
        """Our refinement: :data:`IMPROVED_REFINEMENT` on top of the defaults."""
        return cls(**{**IMPROVED_REFINEMENT, **overrides})


#: Labels a grown entry can carry (``RefineConfig.label``).
REFINE_LABELS = ("self", "teacher", "hindsight")


#: ``era refine --mode``: the paper's algorithm, or ours.
REFINE_MODES = ("paper", "improved")


#: The fields the two modes differ in (every other one is shared).
REFINE_LEVERS = ("label", "relabel", "teacher", "oracle", "min_growth_speed", "min_growth_progress", "stall_steps",
                 "stall_progress", "stall_factor", "reliability_gate", "corrections", "override_factor", "forecast")


#: ``RefineConfig.improved()``: hindsight labels from the sensing-limited oracle for the decisions
#: whose window was unsafe; no hover or no-progress entries; stalls cost reliability; candidates
#: below reliability 0.05 (one collision, or five warnings) are gated out; every decision the
#: verification overrode becomes an entry, and the entries of its proposal lose half their reliability
#: (the warning factor); the check flies the world model, as deployed. Chosen by design (docs/design.md,
#: "Online refinement"), not by the benchmark.
IMPROVED_REFINEMENT: dict[str, Any] = {
    "label": "hindsight", "min_growth_speed": 0.5, "min_growth_progress": 0.05, "stall_steps": 40,
    "reliability_gate": 0.05, "corrections": True, "override_factor": 0.5, "forecast": "tracked",
}


def refine_mode(mode: str, **overrides: Any) -> RefineConfig:
    """The ``paper`` or ``improved`` refinement config, with ``overrides`` on top."""
    if mode not in REFINE_MODES:
        raise ConfigError("mode", mode, f"one of {', '.join(REFINE_MODES)}")
    return RefineConfig.improved(**overrides) if mode == "improved" else RefineConfig.paper(**overrides)
