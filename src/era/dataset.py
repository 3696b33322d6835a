"""The expert data set: VPF demonstrations under the expert spawner (DESIGN §4.2).

Each pair is one step of a goal-reaching episode: the event list ``E_t`` (ragged, stored as
one events array plus offsets), the teacher's command, the nominal velocity, and the
residual action ``a* = v_teacher − v_nominal``, with the ego state and ids.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from . import __version__
from .actions import nominal_velocity
from .config import DatasetConfig, from_dict, to_dict
from .controllers.vpf import VPFController
from .errors import DataFormatError, InputError
from .events import Observation, make_observation
from .io import load_arrays, save_arrays
from .parallel import parallel_map
from .rollout import run_episode
from .seeding import derive_seed
from .world.sim import World
from .world.spawners import ExpertSpawner

KIND = "expert-dataset"
VERSION = 1

_PAIR_FIELDS = ("ego_position", "ego_velocity", "goal", "teacher_velocity", "nominal_velocity", "action")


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
    episode: np.ndarray  # [N] int32 index of the episode among the generated ones
    step: np.ndarray  # [N] int32
    episode_seed: np.ndarray  # [episodes] seed of every generated episode
    episode_kept: np.ndarray  # [episodes] bool, reached the goal (kept)
    episode_steps: np.ndarray  # [episodes] steps run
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


def _episode_task(args: tuple[DatasetConfig, int]) -> dict[str, Any]:
    cfg, index = args
    seed = derive_seed(cfg.seed, index)
    world = World(cfg.world, 1, ExpertSpawner(cfg.spawner))
    teacher = VPFController(cfg.teacher)
    rec = run_episode(world, teacher, seed, cfg.max_steps, cfg.events, keep_observations=True)
    out: dict[str, Any] = {"seed": seed, "steps": rec.steps, "reached": rec.reached}
    if rec.reached:
        obs = rec.observations
        ev = [o.events[0][o.mask[0]] for o in obs]
        goal_delta = np.stack([o.goal_delta[0] for o in obs])
        out.update(
            events=np.concatenate(ev).astype(np.float32) if ev else np.zeros((0, 13), np.float32),
            counts=np.array([len(e) for e in ev], dtype=np.int64),
            ego_position=rec.positions[:-1], ego_velocity=rec.velocities[:-1],
            goal=np.tile(rec.goal, (rec.steps, 1)), teacher_velocity=rec.commands,
            nominal_velocity=nominal_velocity(goal_delta, cfg.teacher.nominal),
        )
        out["action"] = out["teacher_velocity"] - out["nominal_velocity"]
    return out


def generate(config: DatasetConfig | None = None, workers: int = 0, progress: bool = True) -> ExpertDataset:
    """Roll out the teacher for ``config.episodes`` seeded episodes and keep the goal-reaching ones."""
    cfg = config or DatasetConfig()
    results = parallel_map(_episode_task, [(cfg, i) for i in range(cfg.episodes)], workers,
                           desc="expert episodes", progress=progress)
    kept = [(i, r) for i, r in enumerate(results) if r["reached"]]
    counts = np.concatenate([r["counts"] for _, r in kept]) if kept else np.zeros(0, np.int64)
    arrays = {
        name: (np.concatenate([r[name] for _, r in kept]) if kept else np.zeros((0, 3)))
        for name in _PAIR_FIELDS
    }
    return ExpertDataset(
        events=np.concatenate([r["events"] for _, r in kept]) if kept else np.zeros((0, 13), np.float32),
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        episode=np.concatenate([np.full(r["steps"], i, np.int32) for i, r in kept]) if kept else np.zeros(0, np.int32),
        step=np.concatenate([np.arange(r["steps"], dtype=np.int32) for _, r in kept]) if kept else np.zeros(0, np.int32),
        episode_seed=np.array([r["seed"] for r in results], dtype=np.int64),
        episode_kept=np.array([r["reached"] for r in results], dtype=bool),
        episode_steps=np.array([r["steps"] for r in results], dtype=np.int64),
        config=cfg, **arrays,
    )


def save(dataset: ExpertDataset, path: str | os.PathLike) -> None:
    """Write the data set atomically (versioned, hashed)."""
    arrays = {name: getattr(dataset, name) for name in (
        "events", "offsets", *_PAIR_FIELDS, "episode", "step", "episode_seed", "episode_kept", "episode_steps")}
    meta = {"config": to_dict(dataset.config), "pairs": len(dataset), "era_version": __version__}
    save_arrays(path, KIND, VERSION, arrays, meta)


def load(path: str | os.PathLike) -> ExpertDataset:
    """Read a data set, refusing a truncated, corrupted, foreign or other-version file."""
    arrays, meta = load_arrays(path, KIND, VERSION)
    try:
        cfg = from_dict(DatasetConfig, meta["config"])
        ds = ExpertDataset(config=cfg, **arrays)
    except (KeyError, TypeError, ValueError) as exc:
        raise DataFormatError(f"{path}: malformed expert data set ({exc})") from None
    n = len(ds.action)
    if ds.offsets.shape != (n + 1,) or ds.offsets[-1] != len(ds.events) or np.any(np.diff(ds.offsets) < 0):
        raise DataFormatError(f"{path}: event offsets do not match the {n} pairs")
    for name in ("episode", "step", *_PAIR_FIELDS):
        if len(getattr(ds, name)) != n:
            raise DataFormatError(f"{path}: field {name!r} has {len(getattr(ds, name))} rows, expected {n}")
    return ds


def subset_episodes(dataset: ExpertDataset, fraction: float, seed: int) -> ExpertDataset:
    """A seeded share of the data set's goal-reaching episodes, as a data set of its own."""
    episodes = np.unique(dataset.episode)
    n = max(2, int(round(fraction * len(episodes))))
    keep = np.sort(np.random.default_rng(seed + 7).permutation(episodes)[:n])
    if not (0.0 < fraction <= 1.0):
        raise InputError(f"fraction: expected a value in (0, 1], got {fraction!r}")
    keep_pair = np.isin(dataset.episode, keep)
    rows = np.nonzero(keep_pair)[0]
    counts = dataset.counts[rows]
    keep_event = np.repeat(keep_pair, dataset.counts)
    return replace(dataset, events=dataset.events[keep_event],
                   offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                   **{f: getattr(dataset, f)[rows] for f in ("ego_position", "ego_velocity", "goal", "teacher_velocity",
                                                              "nominal_velocity", "action", "episode", "step")})
