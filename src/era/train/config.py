"""The training stages' configs: demonstration data, BC, PPO (pretraining's is ``era.retrieval.config.PretrainConfig``,
which every checkpoint carries; refinement's is in ``era.train.refine.config``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from era.config import require_integer, require_positive
from era.controllers.config import OracleConfig
from era.errors import ConfigError
from era.forecast.config import FORECASTS
from era.world.config import EventConfig, GoalSamplingConfig, VPFConfig, WorldConfig
from era.world.spawners.config import BEHAVIOUR_BLOCKS, PROFILES, ExpertSpawnerConfig

#: ``DatasetConfig.spawner`` / ``teacher`` / ``episode_rule`` choices.
DATASET_SPAWNERS = ("expert", "curriculum", "mix", *BEHAVIOUR_BLOCKS)


#: The traffic blocks ``DatasetConfig.profiles`` may name: the curriculum's profiles and the blocks whose
#: intruders manoeuvre, gust or pursue.
DATASET_PROFILES = (*PROFILES, *BEHAVIOUR_BLOCKS)


DATASET_TEACHERS = ("vpf", "oracle", "planner", "era")


DATASET_RULES = ("reached-only", "all", "trim", "corrections")


@dataclass(frozen=True)
class DatasetConfig:
    """The demonstration set ERA-0's bank is built from (the covering default: docs/definitions.md).

    The default covers what the benchmark flies: ``mix`` flies the VPF teacher under the expert
    spawner in a fifth of the episodes and in the curriculum's medium and extreme profiles (the
    benchmark's blocks) in the rest, up to the benchmark's step limit, and keeps every step of every
    episode (``episode_rule``: measured against the alternatives in docs/results.md). :meth:`paper` is the
    paper's gentle expert set (50 episodes, 1000 steps, expert spawner, VPF, goal-reaching
    episodes only).
    """

    episodes: int = 100
    """Teacher episodes to fly."""
    max_steps: int = 2000
    """Step limit per episode."""
    seed: int = 0
    """Seed of the episodes. Expert episode ``j`` has seed ``derive_seed(seed, j)`` (the paper set's) and the default
    goal; curriculum episode ``j`` of profile ``p`` has seed ``derive_seed(seed, "dataset/p", j)`` and the
    goal :func:`era.world.goals.sample_goal` draws for block ``"dataset/p"``, episode ``j``: names no benchmark
    (``medium``, ``extreme``) or refinement (``refine``) episode uses."""
    spawner: str = "mix"
    """``expert`` (every episode under the expert spawner), ``curriculum`` (episodes alternate over
    ``profiles``), ``mix`` (the first ``round(mix_expert_share · episodes)`` expert, the rest curriculum),
    or one of the blocks whose intruders do not fly straight (``manoeuvre``, ``gust``, ``pursuit``:
    every episode under it)."""
    teacher: str = "vpf"
    """``vpf`` (the VPF teacher, settings ``vpf``) or ``oracle`` (era's privileged planner, settings
    ``oracle``, planning only against what the event trigger admits: its sensing radius is set to
    ``events.sensing_radius``, so its actions depend only on what ERA sees) or ``planner`` (the same search
    on the event list's forecast alone, settings ``oracle``: the deployable planner's commands) or ``era``
    (the checkpoint ``teacher_checkpoint``, verified: what flew after the check of its candidates)."""
    teacher_checkpoint: str | None = None
    """``teacher = "era"``: the ERA checkpoint folder that flies."""
    forecast: str = "tracked"
    """The forecast the ``planner`` teacher and the ``era`` teacher's check fly: a rung of
    :data:`era.forecast.config.FORECASTS` (``tracked``, as they are deployed: the world model's tracks, motion
    models and uncertainty; ``cv``: the raw event list's own, as before)."""
    profiles: tuple[str, ...] = ("medium", "extreme")
    """Blocks the curriculum episodes alternate over (the benchmark's): curriculum profiles, or
    ``manoeuvre`` / ``gust`` / ``pursuit``."""
    mix_expert_share: float = 0.2
    """``mix``: share of the episodes flown under the expert spawner."""
    episode_rule: str = "all"
    """Which pairs are kept: ``reached-only`` (the paper's: goal-reaching episodes, whole), ``all`` (every
    step of every episode), ``trim`` (every episode, less the decisions whose own or next ``trim_horizon − 1``
    outcomes include a collision) or ``corrections`` (teacher ``era`` only: the decisions the forecast's
    check corrected, overridden or handed to the wide search, labelled with what flew instead). ``all``
    keeps the failing episodes' scenes too: ``trim`` drops the teacher's recoveries from the ground,
    and ERA then sinks through it (compared in docs/results.md)."""
    trim_horizon: int = 5
    """H of ``trim`` (as refinement's ``growth_horizon``)."""
    world: WorldConfig = field(default_factory=WorldConfig)
    events: EventConfig = field(default_factory=EventConfig)
    expert: ExpertSpawnerConfig = field(default_factory=ExpertSpawnerConfig)
    """The expert spawner's settings."""
    vpf: VPFConfig = field(default_factory=VPFConfig)
    """The VPF teacher's settings."""
    oracle: OracleConfig = field(default_factory=lambda: OracleConfig(sensing_radius=EventConfig().sensing_radius))
    """The oracle teacher's settings (its ``sensing_radius`` is replaced by ``events.sensing_radius``); the
    planner teacher flies its search."""
    goals: GoalSamplingConfig = field(default_factory=lambda: GoalSamplingConfig())
    """Goal sampling of the curriculum episodes (the benchmark's)."""

    def __post_init__(self) -> None:
        require_integer(self, 1, "episodes", "max_steps", "trim_horizon")
        require_integer(self, 0, "seed")
        if self.spawner not in DATASET_SPAWNERS:
            raise ConfigError("spawner", self.spawner, f"one of {', '.join(DATASET_SPAWNERS)}")
        if self.teacher not in DATASET_TEACHERS:
            raise ConfigError("teacher", self.teacher, f"one of {', '.join(DATASET_TEACHERS)}")
        if self.forecast not in FORECASTS:
            raise ConfigError("forecast", self.forecast, f"one of {', '.join(FORECASTS)}")
        if self.episode_rule not in DATASET_RULES:
            raise ConfigError("episode_rule", self.episode_rule, f"one of {', '.join(DATASET_RULES)}")
        if (self.teacher == "era") != isinstance(self.teacher_checkpoint, str):
            raise ConfigError("teacher_checkpoint", self.teacher_checkpoint,
                              "a checkpoint folder with teacher 'era', and None with any other teacher")
        if self.episode_rule == "corrections" and self.teacher != "era":
            raise ConfigError("episode_rule", self.episode_rule, "'corrections' with teacher 'era' only")
        p = self.profiles
        if not (isinstance(p, tuple) and p and all(x in DATASET_PROFILES for x in p)):
            raise ConfigError("profiles", p, f"a non-empty tuple of blocks among {', '.join(DATASET_PROFILES)}")
        s = self.mix_expert_share
        if not (isinstance(s, (int, float)) and not isinstance(s, bool) and 0.0 <= s <= 1.0):
            raise ConfigError("mix_expert_share", s, "a share in [0, 1]")

    @classmethod
    def paper(cls, **overrides: Any) -> "DatasetConfig":
        """The paper's gentle expert set: 50 VPF episodes of at most 1000 steps under the expert
        spawner, goal-reaching episodes kept whole (``era dataset --mode paper``)."""
        return cls(**{"episodes": 50, "max_steps": 1000, "spawner": "expert", "teacher": "vpf",
                      "episode_rule": "reached-only", **overrides})


#: The MLP baselines' fixed-width observation (BC and PPO): the nearest events kept, and the length
#: goal offsets are shortened to (m).
MLP_NEAREST, MLP_GOAL_RANGE = 8, 10.0


@dataclass(frozen=True)
class BCConfig:
    """BC training settings."""

    nearest: int = MLP_NEAREST
    """Events in the fixed-width observation."""
    goal_range: float | None = MLP_GOAL_RANGE
    """Goal offsets in the observation are shortened to this length (m); None keeps them raw."""
    hidden: tuple[int, ...] = (256, 256)
    epochs: int = 30
    """Training epochs."""
    batch_size: int = 512
    lr: float = 1e-3
    holdout: float = 0.1
    seed: int = 0
    """Training seed."""
    threads: int = 2
    fraction: float = 1.0
    """Share of the expert episodes, in (0, 1] (the paper's 25 % / 50 % rows)."""

    def __post_init__(self) -> None:
        require_integer(self, 1, "nearest", "epochs", "batch_size", "threads")
        require_integer(self, 0, "seed")
        require_positive(self, "lr")
        if not (0.0 < self.fraction <= 1.0):
            raise ConfigError("fraction", self.fraction, "a value in (0, 1]")
        if not (0.0 < self.holdout < 1.0):
            raise ConfigError("holdout", self.holdout, "a fraction in (0, 1)")


#: ~1 hour on 2 cores at the throughput measured here (see docs/results.md).
DEFAULT_PPO_TIMESTEPS = 2_500_000


@dataclass(frozen=True)
class PPOConfig:
    """PPO training settings (stable-baselines3)."""

    timesteps: int = DEFAULT_PPO_TIMESTEPS
    """Training budget in environment steps (the default takes about an hour on 2 cores)."""
    n_envs: int = 4
    """Vectorised environments."""
    nearest: int = MLP_NEAREST
    goal_range: float | None = MLP_GOAL_RANGE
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
    """Training seed."""

    def __post_init__(self) -> None:
        require_integer(self, 1, "timesteps", "n_envs", "nearest", "max_steps", "n_steps", "batch_size", "n_epochs",
                 "eval_every", "eval_episodes", "checkpoint_every")
        require_integer(self, 0, "seed")
        require_positive(self, "lr", "gamma", "gae_lambda")
        if self.ent_coef < 0:
            raise ConfigError("ent_coef", self.ent_coef, "a number >= 0")
