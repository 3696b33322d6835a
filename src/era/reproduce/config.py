"""``era reproduce``'s budget and its named profiles (full, quick, tiny).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, Iterator

from era.config import require_integer
from era.errors import ConfigError
from era.eval.config import (
    LATENCY_BATCHES,
    LATENCY_ITERATIONS,
    LATENCY_WARMUP,
    POWERED_EPISODES,
    POWERED_SEED,
    BenchConfig,
    RobustnessConfig,
)
from era.forecast.config import FORECASTS
from era.retrieval.config import INDEX_KINDS, ERAConfig, PretrainConfig
from era.train.config import BCConfig, DatasetConfig, PPOConfig
from era.train.refine.config import RefineConfig
from era.world.config import EventConfig, WorldConfig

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


@dataclass(frozen=True)
class AblationConfig:
    """``era ablate``: each refinement or verification lever alone and together, on the powered protocol."""

    rows: tuple[str, ...] = ABLATION_STUDIES["refinement"]
    """The variants to build, refine and benchmark (rows of ``ABLATION_ROWS``), ERA-0 of each source with them."""
    refine: RefineConfig = field(default_factory=lambda: RefineConfig(episodes=100, save_every=100))
    """The paper-mode refinement every variant starts from (its budget and seed); a row changes its levers."""
    dataset: DatasetConfig = field(default_factory=lambda: DatasetConfig())
    """The covering data sets (their ``teacher`` is the row's); pretrained as the source checkpoint was."""
    paper_dataset: DatasetConfig = field(default_factory=lambda: DatasetConfig.paper())
    """The ``paper`` row's data: the paper's gentle expert set, pretrained as the source checkpoint was."""
    given_data: str | None = "vpf"
    """The data the given checkpoint was built from (``vpf``: the default covering set, as ``era demo``
    and ``era pretrain`` build it; ``paper``, ``oracle``, ``planner``, or None: none of these), so that a
    row on that data starts from the given checkpoint itself."""
    bench: BenchConfig = field(default_factory=lambda: BenchConfig(episodes=POWERED_EPISODES, seed=POWERED_SEED))
    """The powered protocol: at least 100 episodes per block (tests: fewer) on a seed no training uses."""
    references: tuple[str, ...] = ("vpf", "planner", "oracle")
    """Methods benchmarked beside the variants: the VPF teacher, the deployable planner on the event list's
    forecast, and the privileged ceiling."""
    forecast: str = "cv"
    """The forecast every variant's check, its refinement, the ``planner`` data's teacher and the planner
    reference fly (a rung of :data:`era.forecast.config.FORECASTS`; ``cv``, the raw event list's, as the
    ablation was first measured; ``tracked``, the world model, as ``era bench`` flies them)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.rows, tuple) and self.rows and all(r in ABLATION_ROWS for r in self.rows)):
            raise ConfigError("rows", self.rows, f"a non-empty tuple among {', '.join(ABLATION_ROWS)}")
        if len(set(self.rows)) != len(self.rows):
            raise ConfigError("rows", self.rows, "distinct rows")
        if self.forecast not in FORECASTS:
            raise ConfigError("forecast", self.forecast, f"one of {', '.join(FORECASTS)}")
        if self.given_data not in (None, "paper", "vpf", "oracle", "planner"):
            raise ConfigError("given_data", self.given_data, "paper, vpf, oracle, planner or None")
        if not isinstance(self.references, tuple) or "vpf" not in self.references:
            raise ConfigError("references", self.references, "a tuple of method names holding 'vpf'")
        for name, seed in (("refine.seed", self.refine.seed), ("dataset.seed", self.dataset.seed)):
            if self.bench.seed == seed:
                raise ConfigError("bench.seed", self.bench.seed, f"a seed no training stage uses ({name} is {seed})")


#: The stage whose world every other stage must fly: the expert data ERA-0 is built from.
REFERENCE_WORLD = {WorldConfig: "dataset.world", EventConfig: "dataset.events"}


@dataclass(frozen=True)
class ReproduceConfig:
    """``era reproduce``: every stage's budget. The profiles below fill it in; ``full`` is the
    paper's protocol (§III), ``quick`` a ≤ 20-minute run, ``tiny`` what the test suite runs."""

    profile: str = "full"
    dataset: DatasetConfig = field(default_factory=DatasetConfig.paper)
    """The paper's expert set (``DatasetConfig.paper()``): this pipeline reproduces the paper."""
    pretrain: PretrainConfig = field(default_factory=lambda: PretrainConfig(era=ERAConfig.paper()))
    """ERA-0's pretraining; its ERA is the paper's (``ERAConfig.paper()``: no reliability gate, no coverage
    fallback), so that every ERA row of the report is the paper's pipeline (our extensions have their
    own rows: the ablation's ``fallback``, ``improved`` and ``all``)."""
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
    latency_batches: tuple[int, ...] = LATENCY_BATCHES
    """Comma-separated batch sizes Table IV times."""
    latency_iterations: int = LATENCY_ITERATIONS
    """Timed decisions per stage and batch size."""
    latency_warmup: int = LATENCY_WARMUP
    """Untimed decisions before them."""
    latency_precisions: tuple[str, ...] = ("float32",)
    """Precisions Table IV measures (``era.eval.perf.latency.PRECISIONS``; float16 is gone: this CPU emulates it)."""
    scale_sizes: tuple[int, ...] = (100_000, 300_000, 1_000_000)
    """Synthetic bank sizes Table V grows from the last checkpoint's bank."""
    scale_backends: tuple[str, ...] = ("exact", "hnsw", "ivf")
    """Retrieval indexes Table V measures."""
    robustness: RobustnessConfig | None = None
    """The robustness experiment (fork blocks, imperfect perception, quadrotor dynamics; None: skipped)."""
    ablation: AblationConfig | None = None
    """The ablation (``era ablate``: the full profile runs both studies, refinement and verification) from
    this run's ERA-0, which is the
    ``paper`` row's source (``given_data = "paper"``, ``paper_dataset`` = ``dataset``; None: skipped)."""

    def __post_init__(self) -> None:
        require_integer(self, 1, "ablation_episodes", "validation_max_steps", "latency_iterations")
        if self.ablation is not None and (self.ablation.given_data != "paper"
                                          or self.ablation.paper_dataset != self.dataset):
            raise ConfigError("ablation", self.ablation.given_data,
                              "an ablation whose given data is this run's: given_data 'paper', paper_dataset = dataset")
        require_integer(self, 0, "latency_warmup")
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
        self._require_one_world()

    def _require_one_world(self) -> None:
        """Every nested WorldConfig / EventConfig equals ``dataset``'s: a model trained in one world and
        benchmarked in another reproduces nothing. The first field that differs is named."""
        for path, value in _worlds(self, ""):
            ref_path = REFERENCE_WORLD[type(value)]
            ref = functools.reduce(getattr, ref_path.split("."), self)
            for f in fields(value):
                if getattr(value, f.name) != getattr(ref, f.name):
                    raise ConfigError(f"{path}.{f.name}", getattr(value, f.name),
                                      f"{ref_path}.{f.name} = {getattr(ref, f.name)!r} "
                                      "(every stage of a reproduction flies one world)")


@dataclass(frozen=True)
class DemoConfig:
    """``era demo``'s budget: every stage of the pipeline (data, pretraining, DAgger, refinement,
    benchmark) at a size that runs in about four minutes on 2 cores; its flags start from these."""

    dataset: DatasetConfig = field(default_factory=lambda: DatasetConfig(episodes=40))
    """The covering data set, 40 teacher episodes (about 40,000 pairs)."""
    pretrain: PretrainConfig = field(
        default_factory=lambda: PretrainConfig(epochs=10, bank_every=16, bank_merge_latent=1.5))
    """Ten epochs, and a condensed bank (runs of up to 16 steps within squared latent distance 1.5)."""
    dagger_rounds: int = 1
    """DAgger rounds after pretraining (``era.train.dagger``); the last round's checkpoint is deployed."""
    refine_episodes: int = 20
    """Episodes of improved refinement of the deployed checkpoint (0: none)."""
    bench: BenchConfig = field(default_factory=BenchConfig)
    """The benchmark: 10 episodes per block of medium and extreme, the same for every method."""

    def __post_init__(self) -> None:
        require_integer(self, 0, "dagger_rounds", "refine_episodes")


#: The demo's defaults.
DEMO = DemoConfig()


def _worlds(obj: Any, prefix: str) -> Iterator[tuple[str, Any]]:
    """Every WorldConfig / EventConfig nested in the dataclass ``obj``, with its field path."""
    for f in fields(obj):
        value = getattr(obj, f.name)
        if type(value) in REFERENCE_WORLD:
            yield prefix + f.name, value
        elif is_dataclass(value) and not isinstance(value, type):
            yield from _worlds(value, f"{prefix}{f.name}.")


def reproduce_profile(name: str) -> ReproduceConfig:
    """The named ``era reproduce`` profile: ``full``, ``quick`` or ``tiny``."""
    if name == "full":
        powered = BenchConfig(episodes=POWERED_EPISODES, seed=POWERED_SEED)
        return ReproduceConfig(powered=powered, robustness=RobustnessConfig(),
                               ablation=AblationConfig(rows=ABLATION_ROWS, given_data="paper", bench=powered))
    if name == "quick":  # the paper's data and pretraining; shorter refinement, fewer and shorter runs
        return ReproduceConfig(
            profile="quick", refine=RefineConfig(episodes=100, save_every=50), ablation_episodes=50,
            ppo=PPOConfig(timesteps=50_000, eval_every=25_000, checkpoint_every=25_000),
            bench=BenchConfig(episodes=5), scale_sizes=(100_000,))
    if name == "tiny":
        return ReproduceConfig(
            profile="tiny", dataset=DatasetConfig.paper(episodes=4, seed=2),
            pretrain=PretrainConfig(epochs=2, hidden=32, latent_dim=16, batch_size=128, era=ERAConfig.paper()),
            refine=RefineConfig(episodes=2, save_every=1, max_steps=60), ablation_episodes=1,
            bc=BCConfig(epochs=2, hidden=(32,)),
            ppo=PPOConfig(timesteps=256, n_envs=2, n_steps=128, batch_size=64, n_epochs=1, hidden=(16,),
                          eval_every=256, eval_episodes=1, checkpoint_every=256, max_steps=60),
            bench=BenchConfig(episodes=1, max_steps=60), powered=BenchConfig(episodes=2, max_steps=60, seed=POWERED_SEED),
            validation_max_steps=60,
            latency_batches=(1, 4), latency_iterations=5, latency_warmup=1, latency_precisions=("float32",),
            scale_sizes=(3000,), scale_backends=("exact", "hnsw"),
            ablation=AblationConfig(rows=("paper", "data-oracle", "verify+search"), given_data="paper",
                                    refine=RefineConfig(episodes=1, save_every=1, max_steps=40),
                                    dataset=DatasetConfig(episodes=2, max_steps=40, mix_expert_share=0.5),
                                    paper_dataset=DatasetConfig.paper(episodes=4, seed=2),
                                    bench=BenchConfig(episodes=1, max_steps=40, seed=POWERED_SEED,
                                                      bootstrap_resamples=200)))
    raise ConfigError("profile", name, "one of full, quick, tiny")


REPRODUCE_PROFILES = ("quick", "full", "tiny")
