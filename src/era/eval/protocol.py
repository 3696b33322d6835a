"""The benchmark protocol: seeded blocks, the same episodes for every method.

Each (method, block, episode) is an independent task with its own seeds, so results do not
depend on how many worker processes run them or in which order.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from era.codes import STATIC
from era.controllers.base import Controller
from era.controllers.failsafe import Failsafe
from era.controllers.registry import CONTROLLERS, make_controller
from era.errors import InputError
from era.eval.config import BenchConfig
from era.eval.metrics import EpisodeMetrics, block_row, episode_metrics
from era.eval.recording import Recording, record_episode, recording_name
from era.parallel import parallel_map
from era.seeding import derive_seed
from era.world import goals
from era.world.perception import make_perception
from era.world.rollout import run_episode
from era.world.scenario import Scenario
from era.world.sim import FixedIntruders, World
from era.world.spawners.registry import make_spawner


@dataclass(frozen=True)
class MethodSpec:
    """A method as the result rows name it: ``label`` (e.g. ``era@ep100``), the controller
    ``name`` in :data:`era.controllers.registry.CONTROLLERS`, and the factory's options."""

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
    """Write the episode's flight recording (era.eval.recording) into this folder."""
    label: str | None = None
    """The method's label in the rows (names the recording file)."""


@dataclass(frozen=True)
class BenchResult:
    """Rows (one per method and block) and every episode's metrics."""

    rows: list[dict[str, Any]]
    episodes: list[dict[str, Any]]


def sample_goal(cfg: BenchConfig, block: str, index: int) -> np.ndarray:
    """The seeded goal of episode ``index`` of ``block`` under the protocol (:func:`era.world.goals.sample_goal`)."""
    return goals.sample_goal(cfg.goals, cfg.world, cfg.seed, block, index)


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
        world = World(cfg.world, 1, make_spawner(block))
        return world, seed, {"goal": sample_goal(cfg, block, index), "max_steps": cfg.max_steps, "events": cfg.events,
                             "perception": perception}
    spawner = make_spawner(scenario.spawner) if scenario.spawner else None
    fixed = scenario.intruders
    if cfg.scenario_jitter > 0 and len(fixed.kind):
        fixed = jittered(fixed, cfg.scenario_jitter, np.random.default_rng(derive_seed(cfg.seed, block, index, "jitter")))
    return World(cfg.world, 1, spawner), seed, {
        "start": scenario.start, "goal": scenario.goal, "fixed": fixed,
        "max_steps": scenario.steps or cfg.max_steps, "events": cfg.events, "perception": perception}


def build_controller(name: str, options: dict[str, Any], cfg: BenchConfig) -> Controller:
    """The controller registered as ``name``, inside a :class:`Failsafe` when ``cfg.failsafe`` is set; a method
    that models its sensor (``perception`` among its options) is told the benchmark's perception."""
    if name in CONTROLLERS and "perception" in CONTROLLERS[name].options and "perception" not in options:
        options = {**options, "perception": cfg.perception}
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
        methods: method names (see :data:`era.controllers.registry.CONTROLLERS`).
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
            row = {**block_row(s.label, b, eps, bench=cfg), **ctrl.row_fields()}  # same columns, same order
            rows.append(row)
            episodes += [{"method": s.label, "block": b, "index": i, **e.to_dict()} for i, e in enumerate(eps)]
    return BenchResult(rows, episodes)


def record_methods(methods: list[str], cfg: BenchConfig, block: str | None, index: int, scenario: Scenario | None = None,
                   options: dict[str, Any] | None = None, out_dir: str | os.PathLike | None = None) -> list[Recording]:
    """Run episode ``index`` of ``block`` (or ``scenario``) once per method, on the same seed, and
    record each (written to ``out_dir/METHOD.npz`` when given). ERA methods take ``options``'
    checkpoint; the benchmark's controllers, worlds and seeds."""
    if not methods:
        raise InputError("methods: expected at least one method name")
    if len(set(methods)) != len(methods):
        raise InputError(f"methods: each method once, got {methods}")
    label = f"scenario:{scenario.name}" if scenario is not None else block
    controllers = [build_controller(m, dict(options or {}) if m.startswith("era") else {}, cfg) for m in methods]
    out = []
    for m, ctrl in zip(methods, controllers):
        world, seed, kwargs = make_episode(cfg, label, index, scenario)
        meta = {"method": m, "label": m, "block": label, "index": index, "protocol_seed": cfg.seed,
                "checkpoint": (options or {}).get("checkpoint") if m.startswith("era") else None,
                "scenario": scenario.name if scenario is not None else None}
        _, rec = record_episode(world, ctrl, seed, meta, **kwargs)
        if out_dir is not None:
            rec.save(Path(out_dir) / f"{recording_name(m, label, index)}")
        out.append(rec)
    return out
