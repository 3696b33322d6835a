"""The demonstration data set ERA-0's bank is built from (the covering default: docs/definitions.md).

A teacher (``vpf``, the ``oracle`` planner limited to the event trigger's radius, the deployable
``planner``, or a verified ``era`` checkpoint) flies seeded episodes under a spawner, and every step
becomes a pair: the event list ``E_t`` (ragged, stored as one events array plus offsets), the teacher's
command, the nominal velocity, the residual action ``a* = v_teacher − v_nominal``, the step's outcome,
the ego state and ids.

Which episodes (``DatasetConfig.spawner``):

* ``expert``: the paper's spawner (5 slow intruders ahead), the default goal; episode ``j`` has
  seed ``derive_seed(seed, j)``.
* ``curriculum``: the curriculum's ``profiles`` (the benchmark's blocks, medium and extreme by
  default) in turn, goals drawn by :func:`era.world.goals.sample_goal`; episode ``j`` of
  profile ``p`` is named ``"dataset/p"`` (seed ``derive_seed(seed, "dataset/p", j)``, goal of
  block ``"dataset/p"``), a name that no benchmark or refinement episode uses.
* ``mix`` (the default): the first ``round(mix_expert_share · episodes)`` episodes expert (so they
  are exactly the paper set's first episodes), the rest curriculum.
* ``manoeuvre``, ``gust``, ``pursuit``: every episode under that block (intruders that turn, swerve
  or chase), named ``"dataset/BLOCK"`` as a curriculum profile's are; ``profiles`` may name them too.

Which pairs are kept (``DatasetConfig.episode_rule``): ``reached-only`` keeps the goal-reaching
episodes whole (the paper's rule); ``all`` (the default) keeps every step of every episode;
``trim`` keeps every episode but drops each decision whose own or next ``trim_horizon − 1``
outcomes include a collision (the mirror of refinement's growth rule). Measured (docs/results.md): ``trim``
removes the teacher's recoveries (its steps while it touches the ground or an intruder are
collision steps), and ERA-0 built on it sinks through the ground; ``all`` and ``reached-only``
fly alike, and ``all`` also keeps the hardest scenes, those of the episodes that fail.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np

from era import __version__
from era.artifacts.io import load_arrays, save_arrays
from era.codes import COLLISION
from era.config import from_dict, to_dict
from era.controllers.base import Controller
from era.controllers.era import ERAController
from era.controllers.oracle import OracleController
from era.controllers.planner import PlannerController
from era.controllers.vpf import VPFController
from era.errors import DataFormatError, InputError
from era.forecast.config import forecast_config
from era.parallel import parallel_map
from era.seeding import derive_seed
from era.train.config import DatasetConfig
from era.world.actions import nominal_velocity
from era.world.events import Observation, make_observation
from era.world.goals import sample_goal
from era.world.rollout import run_episode
from era.world.sim import World
from era.world.spawners.config import BEHAVIOUR_BLOCKS, PROFILES
from era.world.spawners.expert import ExpertSpawner
from era.world.spawners.registry import make_spawner

KIND = "expert-dataset"
VERSION = 3  # 3: per-step outcomes, episodes from several spawners, kept by a rule
#: Versions this ERA recognises but refuses, with the reason.
_OBSOLETE = {
    1: "made without a ground (the world let flights through z = 0 and no list held a ground event); "
       "regenerate it with `era dataset`",
    2: "made before data sets recorded each step's outcome and spawner; regenerate it with "
       "`era dataset` (`--mode paper` gives the paper's expert set, the same pairs as before)",
}

#: ``episode_spawner`` codes: index into this tuple.
SPAWNER_NAMES = ("expert", *PROFILES, *BEHAVIOUR_BLOCKS)

_PAIR_FIELDS = ("ego_position", "ego_velocity", "goal", "teacher_velocity", "nominal_velocity", "action")
_ROW_FIELDS = (*_PAIR_FIELDS, "outcome", "episode", "step")


@dataclass(frozen=True)
class ExpertDataset:
    """N demonstration pairs; ``events[offsets[i]:offsets[i+1]]`` is pair i's event list."""

    events: np.ndarray  # [E,13] float32
    offsets: np.ndarray  # [N+1] int64
    ego_position: np.ndarray  # [N,3]
    ego_velocity: np.ndarray  # [N,3]
    goal: np.ndarray  # [N,3]
    teacher_velocity: np.ndarray  # [N,3]
    nominal_velocity: np.ndarray  # [N,3]
    action: np.ndarray  # [N,3] residual a* = teacher − nominal
    outcome: np.ndarray  # [N] int8 SAFE / WARNING / COLLISION of the step the pair's command made
    episode: np.ndarray  # [N] int32 index of the episode among the generated ones
    step: np.ndarray  # [N] int32
    episode_seed: np.ndarray  # [episodes] seed of every generated episode
    episode_kept: np.ndarray  # [episodes] bool, the episode contributed pairs
    episode_steps: np.ndarray  # [episodes] steps run
    episode_reached: np.ndarray  # [episodes] bool, reached the goal
    episode_spawner: np.ndarray  # [episodes] int8, index into SPAWNER_NAMES
    config: DatasetConfig

    def __len__(self) -> int:
        return len(self.action)

    @property
    def counts(self) -> np.ndarray:
        """[N] events per pair."""
        return np.diff(self.offsets)

    def event_list(self, i: int) -> np.ndarray:
        """The [n_i,13] event list of pair ``i``."""
        return self.events[self.offsets[i] : self.offsets[i + 1]]

    def observations(self, indices: np.ndarray | None = None) -> Observation:
        """Pairs ``indices`` (default all) as one padded, validated Observation batch."""
        idx = np.arange(len(self)) if indices is None else np.asarray(indices)
        counts = self.counts[idx]
        K = int(counts.max(initial=0))
        B = len(idx)
        events = np.zeros((B, K, 13))
        mask = np.arange(K)[None, :] < counts[:, None]
        rows, cols = np.nonzero(mask)
        src = self.offsets[idx][rows] + cols
        events[rows, cols] = self.events[src]
        return make_observation(events, mask, self.ego_velocity[idx], self.goal[idx] - self.ego_position[idx])

    def summary(self) -> dict[str, Any]:
        """Pairs, engaged pairs, and per spawner: episodes flown, reached, contributing, pairs."""
        per = {}
        for code, name in enumerate(SPAWNER_NAMES):
            eps = np.nonzero(self.episode_spawner == code)[0]
            if len(eps):
                per[name] = {"episodes": int(len(eps)), "reached": int(self.episode_reached[eps].sum()),
                             "kept": int(self.episode_kept[eps].sum()),
                             "pairs": int(np.isin(self.episode, eps).sum())}
        return {"pairs": len(self), "engaged_pairs": int((self.counts > 0).sum()),
                "collision_pairs": int((self.outcome == COLLISION).sum()), "spawners": per}


# -- the episodes -------------------------------------------------------------------------------


def episode_plan(cfg: DatasetConfig) -> list[tuple[str, int]]:
    """``(spawner, j)`` of every episode, in order: the spawner (``expert`` or a profile) and the
    episode's index among that spawner's episodes (which names its seed and goal)."""
    if cfg.spawner in BEHAVIOUR_BLOCKS:
        return [(cfg.spawner, j) for j in range(cfg.episodes)]
    if cfg.spawner == "expert":
        n_expert = cfg.episodes
    elif cfg.spawner == "curriculum":
        n_expert = 0
    else:
        n_expert = int(round(cfg.mix_expert_share * cfg.episodes))
    plan = [("expert", j) for j in range(n_expert)]
    seen = dict.fromkeys(cfg.profiles, 0)
    for i in range(cfg.episodes - n_expert):
        p = cfg.profiles[i % len(cfg.profiles)]
        plan.append((p, seen[p]))
        seen[p] += 1
    return plan


def episode_name(spawner: str) -> str:
    """The name a curriculum episode's seed and goal are derived under (never a benchmark block's)."""
    return f"dataset/{spawner}"


def episode_setup(cfg: DatasetConfig, spawner: str, j: int) -> tuple[World, int, np.ndarray | None]:
    """The world, seed and goal (None: the world's default) of episode ``j`` of ``spawner``."""
    if spawner == "expert":
        return World(cfg.world, 1, ExpertSpawner(cfg.expert)), derive_seed(cfg.seed, j), None
    name = episode_name(spawner)
    world = World(cfg.world, 1, make_spawner(spawner))  # a curriculum profile, or a manoeuvre / gust / pursuit block
    return world, derive_seed(cfg.seed, name, j), sample_goal(cfg.goals, cfg.world, cfg.seed, name, j)


class CorrectionLog(Controller):
    """A verified ERA teacher that remembers, step by step, whether the forecast's check corrected its
    decision (the fused action overridden or handed to the wide search): the ``corrections`` rule's
    labels."""

    def __init__(self, era: ERAController):
        self.era, self.name, self.v_max = era, era.name, era.v_max
        self.corrected: list[bool] = []

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        super().reset(seed, batch_size)
        self.era.reset(seed, batch_size)
        self.corrected = []

    def _act(self, obs: Observation) -> np.ndarray:
        command = self.era._act(obs)
        dec = self.era.last_decision
        flag = np.zeros(len(command), bool)
        if dec.verification is not None:
            flag[dec.rows] = dec.verification.overridden
        self.corrected.append(bool(flag[0]))
        return command


@lru_cache(maxsize=2)
def _era_checkpoint(path: str):
    from era.retrieval.checkpoint import load

    return load(path)


def make_teacher(cfg: DatasetConfig) -> tuple[Controller, Any]:
    """The teacher and its nominal-velocity settings (residuals are taken against them)."""
    if cfg.teacher == "era":
        ckpt = _era_checkpoint(cfg.teacher_checkpoint)
        era = ERAController(ckpt, verify=True, world=cfg.world, events=cfg.events,
                            world_model=forecast_config(cfg.forecast))
        return CorrectionLog(era), ckpt.era.nominal
    if cfg.teacher == "vpf":
        return VPFController(cfg.vpf), cfg.vpf.nominal
    if cfg.teacher == "planner":
        return (PlannerController(cfg.oracle.search, cfg.world, cfg.events, forecast_config(cfg.forecast)),
                cfg.oracle.nominal)
    return (OracleController(cfg.oracle, sensing_radius=cfg.events.sensing_radius, v_max=cfg.world.v_max),
            cfg.oracle.nominal)


def kept_steps(cfg: DatasetConfig, outcome: np.ndarray, reached: bool,
               corrected: np.ndarray | None = None) -> np.ndarray:
    """[T] bool: the steps of one episode whose pairs ``cfg.episode_rule`` keeps (``corrected`` [T]:
    the decisions the ``era`` teacher's check corrected)."""
    T = len(outcome)
    if cfg.episode_rule == "corrections":
        return np.asarray(corrected, bool)[:T]
    if cfg.episode_rule == "reached-only":
        return np.full(T, bool(reached))
    if cfg.episode_rule == "all":
        return np.ones(T, dtype=bool)
    # trim: drop t when a collision happens at any of t .. t + H − 1
    hit = (outcome == COLLISION).astype(np.int64)
    H = cfg.trim_horizon
    ahead = np.concatenate([np.cumsum(hit[::-1])[::-1], [0]])  # ahead[t] = collisions at t ..
    return (ahead[:T] - ahead[np.minimum(np.arange(T) + H, T)]) == 0


def _episode_task(args: tuple[DatasetConfig, str, int]) -> dict[str, Any]:
    cfg, spawner, j = args
    world, seed, goal = episode_setup(cfg, spawner, j)
    teacher, nominal = make_teacher(cfg)
    rec = run_episode(world, teacher, seed, cfg.max_steps, cfg.events, goal=goal, keep_observations=True)
    keep = kept_steps(cfg, rec.outcome, rec.reached, getattr(teacher, "corrected", None))
    out: dict[str, Any] = {"seed": seed, "steps": rec.steps, "reached": rec.reached,
                           "spawner": SPAWNER_NAMES.index(spawner), "kept": bool(keep.any())}
    if keep.any():
        obs = [o for o, k in zip(rec.observations, keep) if k]
        ev = [o.events[0][o.mask[0]] for o in obs]
        goal_delta = np.stack([o.goal_delta[0] for o in obs])
        out.update(
            events=np.concatenate(ev).astype(np.float32),
            counts=np.array([len(e) for e in ev], dtype=np.int64),
            ego_position=rec.positions[:-1][keep], ego_velocity=rec.velocities[:-1][keep],
            goal=np.tile(rec.goal, (int(keep.sum()), 1)), teacher_velocity=rec.commands[keep],
            nominal_velocity=nominal_velocity(goal_delta, nominal),
            outcome=rec.outcome[keep].astype(np.int8), step=np.nonzero(keep)[0].astype(np.int32),
        )
        out["action"] = out["teacher_velocity"] - out["nominal_velocity"]
    return out


def generate(config: DatasetConfig | None = None, workers: int = 0, progress: bool = True) -> ExpertDataset:
    """Fly the teacher for ``config.episodes`` seeded episodes and keep the pairs its rule keeps."""
    cfg = config or DatasetConfig()
    plan = episode_plan(cfg)
    results = parallel_map(_episode_task, [(cfg, s, j) for s, j in plan], workers,
                           desc=f"{cfg.teacher} episodes", progress=progress)
    kept = [(i, r) for i, r in enumerate(results) if r["kept"]]

    def cat(name: str, empty: np.ndarray) -> np.ndarray:
        return np.concatenate([r[name] for _, r in kept]) if kept else empty

    counts = cat("counts", np.zeros(0, np.int64))
    return ExpertDataset(
        events=cat("events", np.zeros((0, 13), np.float32)),
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        **{name: cat(name, np.zeros((0, 3))) for name in _PAIR_FIELDS},
        outcome=cat("outcome", np.zeros(0, np.int8)),
        episode=np.concatenate([np.full(len(r["step"]), i, np.int32) for i, r in kept]) if kept
        else np.zeros(0, np.int32),
        step=cat("step", np.zeros(0, np.int32)),
        episode_seed=np.array([r["seed"] for r in results], dtype=np.int64),
        episode_kept=np.array([r["kept"] for r in results], dtype=bool),
        episode_steps=np.array([r["steps"] for r in results], dtype=np.int64),
        episode_reached=np.array([r["reached"] for r in results], dtype=bool),
        episode_spawner=np.array([r["spawner"] for r in results], dtype=np.int8),
        config=cfg,
    )


def merge(datasets: list[ExpertDataset]) -> ExpertDataset:
    """The pairs of several data sets as one (episodes renumbered in order; the first one's config,
    which describes its base): the aggregated data of a DAgger round."""
    if not datasets:
        raise InputError("merge: no data sets given")
    first_episode = np.cumsum([0] + [len(d.episode_seed) for d in datasets[:-1]])
    counts = np.concatenate([d.counts for d in datasets])
    cat = lambda name: np.concatenate([getattr(d, name) for d in datasets])  # noqa: E731
    return ExpertDataset(
        events=cat("events"), offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        **{name: cat(name) for name in _PAIR_FIELDS}, outcome=cat("outcome"),
        episode=np.concatenate([d.episode + e for d, e in zip(datasets, first_episode)]).astype(np.int32),
        step=cat("step"), episode_seed=cat("episode_seed"), episode_kept=cat("episode_kept"),
        episode_steps=cat("episode_steps"), episode_reached=cat("episode_reached"),
        episode_spawner=cat("episode_spawner"), config=datasets[0].config)


# -- files --------------------------------------------------------------------------------------

_FILE_FIELDS = ("events", "offsets", *_ROW_FIELDS, "episode_seed", "episode_kept", "episode_steps",
                "episode_reached", "episode_spawner")


def save(dataset: ExpertDataset, path: str | os.PathLike) -> None:
    """Write the data set atomically (versioned, hashed)."""
    arrays = {name: getattr(dataset, name) for name in _FILE_FIELDS}
    meta = {"config": to_dict(dataset.config), "pairs": len(dataset), "era_version": __version__,
            "spawner_names": list(SPAWNER_NAMES)}
    save_arrays(path, KIND, VERSION, arrays, meta)


def load(path: str | os.PathLike) -> ExpertDataset:
    """Read a data set, refusing a truncated, corrupted, foreign or other-version file."""
    try:
        arrays, meta = load_arrays(path, KIND, VERSION)
    except DataFormatError:
        for old, why in _OBSOLETE.items():
            try:
                load_arrays(path, KIND, old)
            except DataFormatError:
                continue
            raise DataFormatError(f"{path}: expert data set format version {old}, {why}") from None
        raise
    try:
        cfg = from_dict(DatasetConfig, meta["config"])
        ds = ExpertDataset(config=cfg, **arrays)
    except (KeyError, TypeError, ValueError) as exc:
        raise DataFormatError(f"{path}: malformed expert data set ({exc})") from None
    n = len(ds.action)
    if ds.offsets.shape != (n + 1,) or ds.offsets[-1] != len(ds.events) or np.any(np.diff(ds.offsets) < 0):
        raise DataFormatError(f"{path}: event offsets do not match the {n} pairs")
    for name in _ROW_FIELDS:
        if len(getattr(ds, name)) != n:
            raise DataFormatError(f"{path}: field {name!r} has {len(getattr(ds, name))} rows, expected {n}")
    m = len(ds.episode_seed)
    for name in ("episode_kept", "episode_steps", "episode_reached", "episode_spawner"):
        if len(getattr(ds, name)) != m:
            raise DataFormatError(f"{path}: field {name!r} has {len(getattr(ds, name))} rows, expected {m}")
    return ds


def subset_episodes(dataset: ExpertDataset, fraction: float, seed: int) -> ExpertDataset:
    """A seeded share of the data set's contributing episodes, as a data set of its own."""
    if not (0.0 < fraction <= 1.0):
        raise InputError(f"fraction: expected a value in (0, 1], got {fraction!r}")
    episodes = np.unique(dataset.episode)
    n = max(2, int(round(fraction * len(episodes))))
    keep = np.sort(np.random.default_rng(seed + 7).permutation(episodes)[:n])
    keep_pair = np.isin(dataset.episode, keep)
    rows = np.nonzero(keep_pair)[0]
    counts = dataset.counts[rows]
    keep_event = np.repeat(keep_pair, dataset.counts)
    return replace(dataset, events=dataset.events[keep_event],
                   offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                   **{f: getattr(dataset, f)[rows] for f in _ROW_FIELDS})
