"""One closed loop of world, events and controller: the episode runner every command shares.

Data generation, the benchmark and (later) refinement all call :func:`run_episode`, so a
step means the same thing everywhere: observe ``E_t`` → decide (timed) → step the world →
classify the new state. A privileged controller (``controller.privileged``, the oracle) is
also handed the world's true state (:meth:`World.truth`) before each decision; copying that
snapshot is the simulator's work and stays outside the timed decision, so the oracle's
reaction time is its planning alone.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from era.codes import is_engaged
from era.world.config import EventConfig
from era.world.events import Observation, observe
from era.world.perception import Perception
from era.world.sim import FixedIntruders, StepOutcome, World


@dataclass
class EpisodeRecord:
    """Everything one episode did, step by step (T steps; positions hold T+1 states)."""

    seed: int
    start: np.ndarray  # [3]
    goal: np.ndarray  # [3]
    positions: np.ndarray  # [T+1,3]
    velocities: np.ndarray  # [T+1,3] actual ego velocity
    commands: np.ndarray  # [T,3]
    min_surface: np.ndarray  # [T] min surface distance after each step (inf: no intruder)
    min_centre: np.ndarray  # [T] min centre distance after each step (inf: no intruder)
    outcome: np.ndarray  # [T] int8 SAFE / WARNING / COLLISION
    engaged: np.ndarray  # [T] bool: E_t holds an intruder (the ground alone does not count), or the step was not safe
    n_events: np.ndarray  # [T] intruder events in E_t (the ground's and a ceiling's events left out)
    decision_s: np.ndarray  # [T] controller wall time per decision (s)
    reached: bool
    observations: list[Observation] = field(default_factory=list)
    """Per-step observations (batch of one), kept only when asked for."""
    traces: list[dict] = field(default_factory=list)
    """Per-step decision traces, kept only when asked for."""
    world: dict[str, np.ndarray] | None = None
    """With ``record``: every intruder slot at each of the T+1 states, ``intr_pos [T+1,M,3]``,
    ``intr_type [T+1,M]``, ``intr_radius [T+1,M]``, ``active [T+1,M]`` (see :mod:`era.eval.recording`)."""

    @property
    def steps(self) -> int:
        return len(self.commands)

    @property
    def final_distance(self) -> float:
        return float(np.linalg.norm(self.positions[-1] - self.goal))


class Policy(Protocol):
    """What the episode loop needs of a controller (``era.controllers.base.Controller`` is one): a
    reset, and commands [B,3] for observations; a ``privileged`` one is also shown the world's truth
    (``see``), and ``act_with_trace`` is used when traces are kept."""

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None: ...

    def act(self, obs: Observation) -> np.ndarray: ...

    def act_with_trace(self, obs: Observation) -> tuple[np.ndarray, list[dict[str, Any]]]: ...


def run_episode(world: World, controller: Policy, seed: int, max_steps: int,
                events: EventConfig | None = None, start: np.ndarray | None = None,
                goal: np.ndarray | None = None, fixed: FixedIntruders | None = None,
                keep_observations: bool = False, keep_traces: bool = False,
                on_step: Callable[[int, Observation, np.ndarray, StepOutcome], None] | None = None,
                record: bool = False, perception: Perception | None = None) -> EpisodeRecord:
    """Run one episode in a single-environment world until the goal or ``max_steps``.

    Args:
        world: a World with ``batch_size == 1`` (its spawner supplies intruders).
        controller: any :class:`Policy` (every ``Controller``); reset here with ``seed``.
        seed: seeds the world's generator and the controller.
        max_steps: step limit.
        events: event extraction settings.
        start, goal, fixed: override the start, the goal, and place scenario intruders.
        keep_observations: also return every observation (for data sets).
        keep_traces: decide through ``act_with_trace`` and keep every trace (for explanations).
        on_step: called after every step with ``(t, E_t, command, outcome)`` (online refinement).
        record: also keep every intruder slot's position, type, radius and activity at every
            state (``EpisodeRecord.world``, for :mod:`era.eval.recording`); off, nothing is copied.
        perception: an :class:`era.world.perception.Perception` (reset here with ``seed``): the controller
            decides on the perceived event list; outcomes and engaged steps stay on the true one.
    """
    if world.batch_size != 1:
        raise ValueError(f"run_episode needs a world with batch_size 1, got {world.batch_size}")
    ev_cfg = events or EventConfig()
    rng = np.random.default_rng(seed)
    controller.reset(seed=seed, batch_size=1)
    state = world.reset(rng, start=start, goal=goal, fixed=fixed)
    if perception is not None:
        perception.reset(seed)
    T = max_steps
    positions = np.empty((T + 1, 3))
    velocities = np.empty((T + 1, 3))
    commands = np.empty((T, 3))
    min_surface = np.empty(T)
    min_centre = np.empty(T)
    outcome = np.empty(T, dtype=np.int8)
    n_events = np.empty(T, dtype=np.int64)
    decision = np.empty(T)
    kept: list[Observation] = []
    traces: list[dict] = []
    positions[0], velocities[0] = state.ego_pos[0], state.ego_vel[0]
    if record:
        M = state.intr_pos.shape[1]
        slots = {"intr_pos": np.empty((T + 1, M, 3)), "intr_type": np.empty((T + 1, M), np.int8),
                 "intr_radius": np.empty((T + 1, M)), "active": np.empty((T + 1, M), bool)}

        def snap(i: int) -> None:
            for name, a in slots.items():
                a[i] = getattr(state, name)[0]

        snap(0)
    t = 0
    reached = False
    while t < T:
        true_obs = observe(state, ev_cfg)
        obs = true_obs if perception is None else observe(perception.perceive(state), ev_cfg)
        if getattr(controller, "privileged", False):  # the oracle: the true state, handed over outside the timed decision
            controller.see(world.truth())
        tic = time.perf_counter()
        if keep_traces:
            cmd, trace = controller.act_with_trace(obs)
            traces.append(trace[0])
        else:
            cmd = controller.act(obs)
        decision[t] = time.perf_counter() - tic
        if keep_observations:
            kept.append(obs)
        out = world.step(cmd)
        if on_step is not None:
            on_step(t, obs, cmd, out)
        commands[t] = cmd[0]
        n_events[t] = true_obs.mask.shape[1] and int(true_obs.intruder_mask[0].sum())
        min_surface[t] = out.min_surface_distance[0]
        min_centre[t] = out.min_centre_distance[0]
        outcome[t] = out.outcome[0]
        positions[t + 1], velocities[t + 1] = state.ego_pos[0], state.ego_vel[0]
        if record:
            snap(t + 1)
        t += 1
        if out.reached[0]:
            reached = True
            break
    engaged = is_engaged(n_events[:t] > 0, outcome[:t])
    return EpisodeRecord(
        seed=seed, start=state.start[0].copy(), goal=state.goal[0].copy(),
        positions=positions[: t + 1], velocities=velocities[: t + 1], commands=commands[:t],
        min_surface=min_surface[:t], min_centre=min_centre[:t], outcome=outcome[:t], engaged=engaged,
        n_events=n_events[:t], decision_s=decision[:t], reached=reached, observations=kept, traces=traces,
        world={k: a[: t + 1] for k, a in slots.items()} if record else None,
    )

