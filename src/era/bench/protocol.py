"""The benchmark protocol (DESIGN §6): seeded blocks, the same episodes for every method.

Each (method, block, episode) is an independent task with its own seeds, so results do not
depend on how many worker processes run them or in which order.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..config import FORK_BLOCKS, STATIC, BenchConfig, CurriculumConfig
from ..controllers import Controller, Failsafe, make_controller
from ..errors import InputError
from ..parallel import parallel_map
from ..perception import make_perception
from ..rollout import run_episode
from ..seeding import derive_seed
from ..world.forks import fork_block_spawner
from ..world.scenario import Scenario
from ..world.sim import FixedIntruders, World
from ..world.spawners import CurriculumSpawner
from .metrics import EpisodeMetrics, block_row, episode_metrics


@dataclass(frozen=True)
class MethodSpec:
    """A method as the result rows name it: ``label`` (e.g. ``era@ep100``), the controller
    ``name`` in :data:`era.controllers.CONTROLLERS`, and the factory's options."""

    label: str
    name: str
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class EpisodeTask:
    """One benchmark episode to run."""

    method: str
    block: str
    index: int
    bench: BenchConfig
    options: dict[str, Any] = field(default_factory=dict)
    scenario: Scenario | None = None
    record_dir: str | None = None
    """Write the episode's flight recording (era.recording) into this folder."""
    label: str | None = None
    """The method's label in the rows (names the recording file)."""


@dataclass(frozen=True)
class BenchResult:
    """Rows (one per method and block) and every episode's metrics."""

    rows: list[dict[str, Any]]
    episodes: list[dict[str, Any]]


def sample_goal(cfg: BenchConfig, block: str, index: int) -> np.ndarray:
    """The seeded goal of episode ``index`` of ``block``: the default goal rotated about the start
    by a uniform yaw and jittered in altitude."""
    rng = np.random.default_rng(derive_seed(cfg.seed, block, index, "goal"))
    start, goal = np.asarray(cfg.world.start), np.asarray(cfg.world.goal)
    yaw = np.deg2rad(rng.uniform(-cfg.goals.yaw_deg, cfg.goals.yaw_deg))
    d = goal - start
    c, s = np.cos(yaw), np.sin(yaw)
    rotated = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
    return start + rotated + np.array([0.0, 0.0, rng.uniform(-cfg.goals.altitude_jitter, cfg.goals.altitude_jitter)])


def jittered(fixed: FixedIntruders, sigma: float, rng: np.random.Generator) -> FixedIntruders:
    """A scenario's intruders with positions (m) and velocities (m/s) perturbed by N(0, sigma²);
    statics stay at rest."""
    moving = (fixed.kind != STATIC)[:, None]
    return replace(fixed, position=fixed.position + rng.normal(0.0, sigma, fixed.position.shape),
                   velocity=fixed.velocity + moving * rng.normal(0.0, sigma, fixed.velocity.shape))


def scenario_episodes(cfg: BenchConfig, scenario: Scenario) -> int:
    """Episodes a scenario gets: one when nothing in it is random (no spawner, no jitter)."""
    return cfg.episodes if (scenario.spawner or cfg.scenario_jitter > 0) else 1


def make_episode(cfg: BenchConfig, block: str, index: int, scenario: Scenario | None = None
                 ) -> tuple[World, int, dict[str, Any]]:
    """The world, seed and ``run_episode`` keyword arguments of one benchmark episode."""
    seed = derive_seed(cfg.seed, block, index)
    perception = make_perception(cfg.perception)
    if scenario is None:
        world = World(cfg.world, 1, block_spawner(block))
        return world, seed, {"goal": sample_goal(cfg, block, index), "max_steps": cfg.max_steps, "events": cfg.events,
                             "perception": perception}
    spawner = CurriculumSpawner(CurriculumConfig(profile=scenario.spawner)) if scenario.spawner else None
    fixed = scenario.intruders
    if cfg.scenario_jitter > 0 and len(fixed.kind):
        fixed = jittered(fixed, cfg.scenario_jitter, np.random.default_rng(derive_seed(cfg.seed, block, index, "jitter")))
    return World(cfg.world, 1, spawner), seed, {
        "start": scenario.start, "goal": scenario.goal, "fixed": fixed,
        "max_steps": scenario.steps or cfg.max_steps, "events": cfg.events, "perception": perception}


def block_spawner(block: str):
    """The spawner of a benchmark block: a curriculum profile (``PROFILES``) or a family in
    :data:`BLOCK_FAMILIES` (the one place to add a family of blocks)."""
    if block in BLOCK_FAMILIES:
        return BLOCK_FAMILIES[block](block)
    return CurriculumSpawner(CurriculumConfig(profile=block))


#: Benchmark blocks beyond the curriculum profiles: block name -> spawner factory (called with the name).
BLOCK_FAMILIES = {name: fork_block_spawner for name in FORK_BLOCKS}


def build_controller(name: str, options: dict[str, Any], cfg: BenchConfig) -> Controller:
    """The controller registered as ``name``, inside a :class:`Failsafe` when ``cfg.failsafe`` is set."""
    controller = make_controller(name, **options)
    return Failsafe(controller) if cfg.failsafe else controller


def run_record(task: EpisodeTask) -> tuple[Any, dict[str, int]]:
    """Run one benchmark episode; its full record and the controller's counters."""
    controller = build_controller(task.method, task.options, task.bench)
    world, seed, kwargs = make_episode(task.bench, task.block, task.index, task.scenario)
    return run_episode(world, controller, seed, **kwargs), controller.stats()


def run_task(task: EpisodeTask) -> EpisodeMetrics:
    """Run one benchmark episode (in whatever process) and summarise it; with ``record_dir``,
    also write its recording there (the same episode: the same commands and metrics)."""
    rec, stats = run_recorded(task) if task.record_dir else run_record(task)
    return episode_metrics(rec, task.bench.world.dt, stats)


def run_recorded(task: EpisodeTask) -> tuple[Any, dict[str, int]]:
    """:func:`run_record`, keeping and writing everything the episode did (``era bench --record``)."""
    from pathlib import Path

    from ..recording import record_episode, recording_name

    controller = build_controller(task.method, task.options, task.bench)
    world, seed, kwargs = make_episode(task.bench, task.block, task.index, task.scenario)
    label = task.label or task.method
    meta = {"method": task.method, "label": label, "block": task.block, "index": task.index,
            "checkpoint": task.options.get("checkpoint"), "scenario": task.scenario.name if task.scenario else None,
            "protocol_seed": task.bench.seed}
    rec, recording = record_episode(world, controller, seed, meta, **kwargs)
    recording.save(Path(task.record_dir) / recording_name(label, task.block, task.index))
    return rec, controller.stats()


def run_benchmark(methods: list[str], config: BenchConfig | None = None,
                  options: dict[str, dict[str, Any]] | None = None, scenario: Scenario | None = None,
                  progress: bool = True, record_dir: str | None = None) -> BenchResult:
    """Run every method on every block (or on one scenario) and build the result rows.

    Args:
        methods: method names (see :data:`era.controllers.CONTROLLERS`).
        config: the protocol.
        options: per-method keyword options for the controller factory.
        scenario: run this encounter instead of the blocks.
        record_dir: write every episode's recording into this folder (``LABEL_BLOCK_INDEX.npz``).
    """
    if not methods:
        raise InputError("methods: expected at least one method name")
    specs = [MethodSpec(m, m, (options or {}).get(m, {})) for m in methods]
    return run_methods(specs, config, scenario, progress, record_dir)


def run_methods(specs: list[MethodSpec], config: BenchConfig | None = None, scenario: Scenario | None = None,
                progress: bool = True, record_dir: str | None = None) -> BenchResult:
    """:func:`run_benchmark` for labelled methods: the same controller may appear several times
    with different options (checkpoints, ablations); rows carry the labels."""
    cfg = config or BenchConfig()
    if not specs:
        raise InputError("methods: expected at least one method")
    labels = [s.label for s in specs]
    if len(set(labels)) != len(labels):
        raise InputError(f"methods: labels must be unique, got {labels}")
    for s in specs:
        build_controller(s.name, s.options, cfg)  # fail fast on unknown names or options
    blocks = [f"scenario:{scenario.name}"] if scenario else list(cfg.blocks)
    if scenario is not None and scenario.intruders.kind.size > cfg.world.max_intruders:
        raise InputError(f"intruders: {scenario.intruders.kind.size} exceed max_intruders = {cfg.world.max_intruders}")
    episodes = scenario_episodes(cfg, scenario) if scenario is not None else cfg.episodes
    record = None if record_dir is None else str(record_dir)
    tasks = [(s.label, EpisodeTask(s.name, b, i, cfg, s.options, scenario, record, s.label))
             for b in blocks for s in specs for i in range(episodes)]
    metrics = parallel_map(run_task, [t for _, t in tasks], cfg.workers, desc="benchmark episodes", progress=progress)
    rows, episodes = [], []
    for b in blocks:
        for s in specs:
            eps = [e for (label, t), e in zip(tasks, metrics) if t.block == b and label == s.label]
            ctrl = build_controller(s.name, s.options, cfg)
            row = block_row(s.label, b, eps, bank_size=ctrl.bank_size, checkpoint_episodes=ctrl.checkpoint_episodes,
                            bench=cfg)
            rows.append(row)
            episodes += [{"method": s.label, "block": b, "index": i, **e.to_dict()} for i, e in enumerate(eps)]
    return BenchResult(rows, episodes)
