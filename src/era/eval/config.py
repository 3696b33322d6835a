"""The evaluation configs: the benchmark protocol, the robustness blocks, the refinement ablation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from era.config import require_integer, require_non_negative, require_positive
from era.errors import ConfigError
from era.train.config import DatasetConfig
from era.train.refine_config import RefineConfig
from era.world.config import DYNAMICS, PERCEPTION_PRESETS, EventConfig, GoalSamplingConfig, WorldConfig
from era.world.spawners.registry import BLOCKS

#: ``era latency``'s defaults (Table IV of ``era reproduce`` too): batch sizes, timed decisions per stage
#: and batch size, untimed decisions before them.
LATENCY_BATCHES, LATENCY_ITERATIONS, LATENCY_WARMUP = (1, 256), 200, 30


@dataclass(frozen=True)
class BenchConfig:
    """The benchmark protocol."""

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
    """Run every controller inside ``era.controllers.failsafe.Failsafe`` (rows then carry ``failsafe_rate``)."""
    bootstrap_resamples: int = 2000
    """Bootstrap resamples behind every rate's 95 % interval (``era.eval.stats``); 0: no intervals."""
    deadlock_radius: float = 5.0
    """A deadlock: the episode hit the step limit (the goal not reached) within this distance of the goal (m)."""
    perception: str = "clean"
    """Perception preset the controllers see the world through (``PERCEPTION_PRESETS``: clean / noisy / degraded)."""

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
        require_integer(self, 1, "episodes", "max_steps")
        require_integer(self, 0, "seed", "workers", "bootstrap_resamples")


#: ``era ablate``'s studies and their rows (``era.reproduce.ablation.VARIANTS`` says what each one
#: changes):
#:
#: * ``refinement``: the paper's refinement, each refinement lever alone on top of it, our ``improved``
#:   mode (its levers together) and ``all`` (with the covering oracle data and the coverage fallback too);
#: * ``verification``: the deployed ERA-0 checked against the event list's forecast without and with the
#:   wide search, refined with its corrections, re-pretrained on them (DAgger rounds), pretrained on the
#:   planner's data, and the planner's data with refinement.
ABLATION_STUDIES: dict[str, tuple[str, ...]] = {
    "refinement": ("paper", "data-vpf", "data-oracle", "progress", "reliability", "teacher", "hindsight", "fallback",
                   "improved", "all"),
    "verification": ("verify", "verify+search", "verify+corrections", "verify+retrain", "verify+planner-data",
                     "verify+all"),
}
ABLATION_ROWS = tuple(row for rows in ABLATION_STUDIES.values() for row in rows)


#: The powered protocol (the ablation's benchmark, and ``era reproduce --profile full``'s powered
#: table): episodes per block, and a base seed that no training stage (data set, refinement, PPO)
#: and not the paper's 10-episode table uses.
POWERED_EPISODES, POWERED_SEED = 100, 1_000_003


@dataclass(frozen=True)
class AblationConfig:
    """``era ablate``: each refinement or verification lever alone and together, on the powered protocol."""

    rows: tuple[str, ...] = ABLATION_STUDIES["refinement"]
    """The variants to build, refine and benchmark (any of ``ABLATION_ROWS``; ERA-0 of each source comes too)."""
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
    bench: BenchConfig = field(default_factory=lambda: BenchConfig(episodes=POWERED_EPISODES, seed=POWERED_SEED))
    """The powered protocol: at least 100 episodes per block (tests: fewer) on a seed no training uses."""
    references: tuple[str, ...] = ("vpf", "planner", "oracle")
    """Methods benchmarked beside the variants: the VPF teacher, the deployable planner on the event list's
    forecast, and the privileged ceiling."""

    def __post_init__(self) -> None:
        if not (isinstance(self.rows, tuple) and self.rows and all(r in ABLATION_ROWS for r in self.rows)):
            raise ConfigError("rows", self.rows, f"a non-empty tuple among {', '.join(ABLATION_ROWS)}")
        if len(set(self.rows)) != len(self.rows):
            raise ConfigError("rows", self.rows, "distinct rows")
        if self.given_data not in (None, "paper", "vpf", "oracle", "planner"):
            raise ConfigError("given_data", self.given_data, "paper, vpf, oracle, planner or None")
        if not isinstance(self.references, tuple) or "vpf" not in self.references:
            raise ConfigError("references", self.references, "a tuple of method names holding 'vpf'")
        for name, seed in (("refine.seed", self.refine.seed), ("dataset.seed", self.dataset.seed)):
            if self.bench.seed == seed:
                raise ConfigError("bench.seed", self.bench.seed, f"a seed no training stage uses ({name} is {seed})")
