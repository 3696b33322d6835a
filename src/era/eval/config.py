"""The evaluation configs: the benchmark protocol and the robustness blocks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from era.config import require_integer, require_non_negative, require_positive
from era.errors import ConfigError
from era.world.config import DYNAMICS, PERCEPTION_PRESETS, EventConfig, GoalSamplingConfig, WorldConfig
from era.world.spawners.registry import BLOCKS

#: ``era latency``'s defaults (Table IV of ``era reproduce`` too): batch sizes, timed decisions per stage
#: and batch size, untimed decisions before them.
LATENCY_BATCHES, LATENCY_ITERATIONS, LATENCY_WARMUP = (1, 256), 200, 30
#: ``mppi`` above batch 1 (its sampling costs milliseconds per row: seconds a decision at batch 256) is timed on at
#: most this many decisions, after at most this many untimed ones.
LATENCY_MPPI_BATCH_ITERATIONS, LATENCY_MPPI_BATCH_WARMUP = 20, 3


@dataclass(frozen=True)
class BenchConfig:
    """The benchmark protocol."""

    blocks: tuple[str, ...] = ("medium", "extreme")
    episodes: int = 10
    """Benchmark episodes per block."""
    max_steps: int = 2000
    """Step limit per episode."""
    seed: int = 0
    """Protocol seed (the episodes' goals and intruders)."""
    workers: int = 0
    """Local worker processes (0: every core)."""
    world: WorldConfig = field(default_factory=WorldConfig)
    events: EventConfig = field(default_factory=EventConfig)
    goals: GoalSamplingConfig = field(default_factory=GoalSamplingConfig)
    scenario_jitter: float = 0.0
    """With a scenario: perturb its intruders' positions (m) and velocities (m/s) by a seeded Gaussian of
    this standard deviation, drawn anew for every episode (0: the scenario runs once)."""
    failsafe: bool = False
    """Fly every method inside ``era.controllers.failsafe.Failsafe`` (bad, stale or failing decisions become
    safe commands, counted in ``failsafe_rate``)."""
    bootstrap_resamples: int = 2000
    """Bootstrap resamples behind every rate's 95 % interval (``era.eval.stats``); 0: no intervals."""
    deadlock_radius: float = 5.0
    """A deadlock: the episode hit the step limit (the goal not reached) within this distance of the goal (m)."""
    perception: str = "clean"
    """What the controllers see: clean, noisy or degraded detections (``era.world.perception``); collisions
    are judged on the true state."""

    def __post_init__(self) -> None:
        if self.perception not in PERCEPTION_PRESETS:
            raise ConfigError("perception", self.perception, f"one of {', '.join(PERCEPTION_PRESETS)}")
        require_non_negative(self, "scenario_jitter")
        if not isinstance(self.failsafe, bool):
            raise ConfigError("failsafe", self.failsafe, "true or false")
        if not self.blocks:
            raise ConfigError("blocks", self.blocks, "at least one block")
        for block in self.blocks:
            if block not in BLOCKS:
                raise ConfigError("blocks", block, f"one of {', '.join(BLOCKS)}")
        require_integer(self, 1, "episodes", "max_steps")
        require_integer(self, 0, "seed")
        require_integer(self, 0, "workers")
        require_integer(self, 0, "bootstrap_resamples")
        if 0 < self.bootstrap_resamples < 100:
            raise ConfigError("bootstrap_resamples", self.bootstrap_resamples, "0 (no intervals) or an integer >= 100")
        require_positive(self, "deadlock_radius")


@dataclass(frozen=True)
class RobustnessConfig:
    """``era robustness``: every method on the new blocks under every perception / dynamics condition."""

    blocks: tuple[str, ...] = ("medium", "fork", "fork-dense", "manoeuvre", "pursuit", "gust")
    """Benchmark blocks: a curriculum profile, the dilemma (fork) blocks, and the blocks whose intruders
    do not fly straight, where a constant-velocity forecast is wrong."""
    reference: str | None = "planner"
    """Every other method is read against this one, episode by episode, in the first condition (None: no
    paired verdicts; a method not flown is skipped)."""
    conditions: tuple[str, ...] = ("clean/point", "noisy/point", "degraded/point", "clean/quadrotor",
                                   "degraded/quadrotor")
    """Comma-separated PERCEPTION/DYNAMICS pairs; the first is the reference the losses are measured from."""
    episodes: int = 10
    """Episodes per block and condition."""
    max_steps: int = 2000
    """Step limit per episode."""
    seed: int = 0
    """Protocol seed (every condition meets the same episode seeds and goals)."""
    workers: int = 0
    """Local worker processes (0: every core)."""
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
        require_integer(self, 1, "episodes", "max_steps")
        require_integer(self, 0, "seed", "workers", "bootstrap_resamples")


#: The powered protocol (the ablation's benchmark, and ``era reproduce --profile full``'s powered
#: table): episodes per block, and a base seed that no training stage (data set, refinement, PPO)
#: and not the paper's 10-episode table uses.
POWERED_EPISODES, POWERED_SEED = 100, 1_000_003


