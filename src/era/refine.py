"""Online refinement (Algorithm 1, lines 9–10; DESIGN §5): ERA improves itself while it flies.

Episodes run under the adversarial curriculum with the ERA controller acting. Online, after
every step: the entries that shaped a warning or collision decision lose reliability; an
executed ``(z, a)`` whose next ``H`` outcomes were safe joins the bank (near-duplicates are
merged). After every episode: ``Ψ`` is refit on recent observed transitions with ``Γ`` fixed
and its spectrum clamped (unless the ``R_phys`` term is switched off); the episode's
transitions and summary are committed to the SQLite log in one transaction. The encoder never
changes. Every ``save_every`` episodes a full checkpoint (``RUN/ep100`` …) is written
atomically, with the refinement state inside, so a killed run resumes from the last one and
reproduces the uninterrupted run exactly.

That is the paper's algorithm (``RefineConfig.paper()``, the field defaults). Our levers (issue
#15, ``RefineConfig.improved()``), each a field that is off in the paper's mode:

* **Corrected growth** (``label``): a settled engaged decision whose window was unsafe (or every
  one, ``relabel = all``) grows an entry labelled by a better actor at the visited state: the VPF
  teacher on ``E_t`` (``online-teacher``, DAgger), or the sensing-limited oracle on the world's true
  state at that step (``online-oracle``, hindsight; the refine loop keeps the last ``H`` truth
  snapshots in a ring). Its ``z_next`` is the one-step kinematic successor under the label, as for
  expert entries. Safe windows grow ERA's own action (``online-self``).
* **Progress-aware growth** (``min_growth_speed``, ``min_growth_progress``): no entry whose command
  is near zero, nor an own-action entry whose window made no goal progress (the hover entries
  behind the goal-side deadlock); **stalls** (``stall_steps``): a safe engaged step after which the
  ego gained less than ``stall_progress`` on the goal over ``stall_steps`` steps costs the entries
  that shaped it ``stall_factor`` of their reliability.
* **Absolute reliability** (``reliability_gate``): written into the refined checkpoint's ERA config,
  so candidates below it are gated out before the softmax (:mod:`era.policy`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from . import checkpoint as ckpt_io
from .actions import nominal_velocity, speed_clip
from .bank import SOURCE_ONLINE_ORACLE, SOURCE_ONLINE_SELF, SOURCE_ONLINE_TEACHER
from .bench.protocol import sample_goal
from .checkpoint import Checkpoint
from .confidence import Calibration, refreshed
from .config import (
    COLLISION,
    PROFILES,
    REFINE_LEVERS,
    SAFE,
    WARNING,
    BenchConfig,
    CurriculumConfig,
    RefineConfig,
    to_dict,
)
from .controllers.base import Controller
from .dynamics import update_psi
from .errors import InputError
from .events import kinematic_successor, observe
from .io import load_arrays, read_json, read_manifest, save_arrays, save_figure, write_json, write_text
from .outputs import check_output
from .policy import ERAController, used_entries
from .rewards import step_reward
from .rollout import run_episode
from .seeding import derive_seed
from .translog import TransitionLog
from .world.sim import World
from .world.spawners import CurriculumSpawner

STATE_FILE = "refine_state.npz"
#: The coverage calibration the run flies with (``RefineConfig.recalibrate_every``), beside each run checkpoint.
FLIGHT_CALIBRATION_FILE = "refine_calibration.npz"
STATE_KIND, STATE_VERSION = "refine-state", 1
RUN_FORMAT, RUN_VERSION = "era-refine-run", 2  # 2: run.json carries its content hash


# -- curriculum schedule ---------------------------------------------------------------------


def difficulty(cfg: RefineConfig, total_steps: int, recent_success: float) -> float:
    """``clip(base + gain·sigmoid(sharpness·(steps/ramp − 0.5)) + success_gain·recent, 0, 1)``."""
    progress = 1.0 / (1.0 + math.exp(-cfg.schedule_sharpness * (total_steps / cfg.ramp_steps - 0.5)))
    return float(min(1.0, max(0.0, cfg.difficulty_base + cfg.difficulty_gain * progress
                              + cfg.success_gain * recent_success)))


def profile_for(cfg: RefineConfig, d: float) -> str:
    """The curriculum profile (and so the active intruder count) of difficulty ``d``."""
    names = list(PROFILES)
    return names[int(np.searchsorted(np.asarray(cfg.profile_edges), d, side="right"))]


# -- state ------------------------------------------------------------------------------------


@dataclass
class RefineState:
    """Everything besides the checkpoint that the next episode depends on."""

    episodes_done: int = 0
    total_steps: int = 0
    recent: list[float] = field(default_factory=list)
    window_z: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    window_a: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    window_zn: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))

    def recent_success(self, n: int) -> float:
        tail = self.recent[-n:]
        return float(np.mean(tail)) if tail else 0.0

    def save(self, path: Path) -> None:
        save_arrays(path, STATE_KIND, STATE_VERSION,
                    {"window_z": self.window_z, "window_a": self.window_a, "window_zn": self.window_zn,
                     "recent": np.asarray(self.recent, np.float64)},
                    {"episodes_done": self.episodes_done, "total_steps": self.total_steps})

    @classmethod
    def load(cls, path: Path) -> "RefineState":
        arrays, meta = load_arrays(path, STATE_KIND, STATE_VERSION)
        return cls(int(meta["episodes_done"]), int(meta["total_steps"]), arrays["recent"].tolist(),
                   arrays["window_z"], arrays["window_a"], arrays["window_zn"])


# -- one episode ------------------------------------------------------------------------------

#: Per-episode lever counters (the log's episode extras; none in the paper's mode).
LEVER_COUNTERS = ("grown_self", "grown_teacher", "grown_oracle", "relabelled", "skipped_slow", "skipped_no_progress",
                  "stalled")
_GROWN = {SOURCE_ONLINE_SELF: "grown_self", SOURCE_ONLINE_TEACHER: "grown_teacher", SOURCE_ONLINE_ORACLE: "grown_oracle"}


class _TruthTap(Controller):
    """ERA flying as ever, under a controller the episode runner takes for privileged: the true
    state it hands over before each decision goes into ``ring`` (hindsight labels), never to ERA."""

    privileged = True

    def __init__(self, controller: ERAController, ring: deque):
        self.controller, self.ring = controller, ring
        self.name, self.v_max = controller.name, controller.v_max

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        self.controller.reset(seed, batch_size)
        self.ring.clear()

    def see(self, truth: Any) -> None:
        self.ring.append(truth)

    def act(self, obs):
        return self.controller.act(obs)

    def stats(self) -> dict[str, int]:
        return self.controller.stats()


class _EpisodeLearner:
    """The per-step online updates of one episode (reliability, growth) and its records."""

    def __init__(self, ckpt: Checkpoint, cfg: RefineConfig, controller: ERAController, episode: int, goal_distance: float):
        self.ckpt, self.cfg, self.ctrl, self.episode = ckpt, cfg, controller, episode
        self.prev_goal = self.start_goal = goal_distance
        self.goal_after: list[float] = []  # goal distance after each step (m)
        self.speed: list[float] = []  # executed command speed of each step (m/s)
        self.truths: deque = deque(maxlen=cfg.growth_horizon)  # the true states of the last H decisions
        self.counts = dict.fromkeys(LEVER_COUNTERS, 0)
        self.relabel_s = 0.0
        self._labeller: Any = None
        if cfg.label == "teacher":
            from .controllers.vpf import VPFController

            self._labeller = VPFController(cfg.teacher)
        elif cfg.label == "hindsight":
            from .controllers.oracle import OracleController

            self._labeller = OracleController(cfg.oracle, v_max=ckpt.era.v_max)
        dim = ckpt.encoder.latent_dim
        self.obs: list = []
        self.z: list[np.ndarray] = []
        self.a: list[np.ndarray] = []
        self.engaged_dec: list[bool] = []
        self.used: list[np.ndarray] = []
        self.outcome: list[int] = []
        self.reward: list[float] = []
        self.engaged: list[bool] = []
        self.zero = np.zeros(dim, np.float32)
        self.appended = self.merged = self.replaced = self.downweighted = 0

    def __call__(self, t: int, obs, cmd, out) -> None:
        cfg, bank = self.cfg, self.ckpt.bank
        dec = self.ctrl.last_decision
        on = len(dec.rows) == 1
        self.obs.append(obs)
        self.z.append(dec.z[0] if on else self.zero)
        self.a.append(dec.residual[0].astype(np.float32))
        self.engaged_dec.append(on)
        self.used.append(used_entries(dec, 0) if on else np.zeros(0, np.int64))
        o = int(out.outcome[0])
        self.outcome.append(o)
        engaged = bool(obs.intruder_mask.any()) or o != SAFE  # as the benchmark counts (the ground alone: no)
        self.engaged.append(engaged)
        gd = float(out.goal_distance[0])
        r = step_reward(out.outcome, out.min_surface_distance, np.array([self.prev_goal - gd]), np.array([engaged]),
                        out.newly_reached, cfg.reward)
        self.prev_goal = gd
        self.goal_after.append(gd)
        self.speed.append(float(np.sqrt(np.dot(cmd[0], cmd[0]))))
        self.reward.append(float(r[0]))
        # reliability: the entries that shaped this (and optionally the previous) decisions
        if o in (WARNING, COLLISION):
            factor = cfg.warning_factor if o == WARNING else cfg.collision_factor
            blamed = np.concatenate(self.used[max(0, t - cfg.blame_steps): t + 1])
            if blamed.size:
                bank.downweight(blamed, factor, cfg.rho_min)
                self.downweighted += int(blamed.size)
        # stall: a safe engaged step that ends stall_steps steps of (almost) no goal progress
        n = cfg.stall_steps
        if n and o == SAFE and on and t + 1 >= n:
            before = self.goal_after[t - n] if t >= n else self.start_goal
            if before - gd < cfg.stall_progress and self.used[t].size:
                bank.downweight(self.used[t], cfg.stall_factor, cfg.rho_min)
                self.counts["stalled"] += 1
        # growth: decision c = t − H + 1 is settled once its H outcomes are in
        c = t - cfg.growth_horizon + 1
        if c >= 0 and self.engaged_dec[c]:
            self._settle(c, t)

    def _settle(self, c: int, t: int) -> None:
        """Grow (or not) the entry of settled decision ``c`` (its window: steps ``c … t``)."""
        cfg = self.cfg
        safe = all(x == SAFE for x in self.outcome[c: t + 1])
        if cfg.label != "self" and (cfg.relabel == "all" or not safe):
            tic = time.perf_counter()
            a, source, speed = self._relabel(c)
            self.counts["relabelled"] += 1
            if cfg.min_growth_speed and speed < cfg.min_growth_speed:
                self.counts["skipped_slow"] += 1
            else:
                self._grow(c, a, self._successor(c, a), source)
            self.relabel_s += time.perf_counter() - tic
            return
        if not safe:
            return
        if cfg.min_growth_speed and self.speed[c] < cfg.min_growth_speed:
            self.counts["skipped_slow"] += 1
            return
        if cfg.min_growth_progress is not None:
            before = self.goal_after[c - 1] if c else self.start_goal
            if before - self.goal_after[t] < cfg.min_growth_progress:
                self.counts["skipped_no_progress"] += 1
                return
        self._grow(c, self.a[c], self.z[c + 1], SOURCE_ONLINE_SELF)

    def _relabel(self, c: int) -> tuple[np.ndarray, int, float]:
        """The label's residual at decision ``c``'s state, its source code and its command's speed."""
        obs = self.obs[c]
        if self.cfg.label == "teacher":
            cmd, source = self._labeller.act(obs), SOURCE_ONLINE_TEACHER
        else:  # the ring holds the true states of decisions c … t, oldest first
            cmd, source = self._labeller.plan(self.truths[0])[0], SOURCE_ONLINE_ORACLE
        era = self.ckpt.era
        nominal = nominal_velocity(obs.goal_delta, era.nominal)
        command = speed_clip(cmd, era.v_max)
        return (command - nominal)[0].astype(np.float32), source, float(np.sqrt(np.dot(command[0], command[0])))

    def _successor(self, c: int, a: np.ndarray) -> np.ndarray:
        """``z_next`` of a relabelled entry: the one-step kinematic successor of ``E_c`` under the
        label's command, encoded (as expert entries get theirs)."""
        from .encoder import encode

        obs, era, w = self.obs[c], self.ckpt.era, self.cfg.world
        command = speed_clip(nominal_velocity(obs.goal_delta, era.nominal) + a[None].astype(np.float64), era.v_max)
        nxt = kinematic_successor(obs, command, w.dt, w.a_max, self.cfg.events.sensing_radius)
        return encode(self.ckpt.encoder, nxt)[0] if nxt.mask.any() else self.zero

    def _grow(self, c: int, a: np.ndarray, z_next: np.ndarray, source: int) -> None:
        cfg, bank = self.cfg, self.ckpt.bank
        z = self.z[c]
        d, i = bank.search(z[None], 1)
        if d[0, 0] < cfg.merge_distance2 and np.linalg.norm(bank.action[i[0, 0]] - a) < cfg.merge_action:
            self.merged += 1
            return
        if cfg.capacity is not None and len(bank) >= cfg.capacity:
            # "nearest": the new experience supersedes the entry it makes most redundant
            j = int(i[0, 0]) if cfg.replacement == "nearest" else bank.eviction_candidate(cfg.replacement)
            bank.replace(j, z, a, z_next, source, self.episode, c)
            self.replaced += 1
        else:
            bank.add(z[None], a[None], z_next[None], source, self.episode, c)
            self.appended += 1
        self.counts[_GROWN[source]] += 1


def refine_episode(ckpt: Checkpoint, cfg: RefineConfig, state: RefineState, log: TransitionLog) -> dict[str, Any]:
    """Run refinement episode ``state.episodes_done``, update the model and the state, log it."""
    tic = time.perf_counter()
    ep = state.episodes_done
    d = difficulty(cfg, state.total_steps, state.recent_success(cfg.recent_window))
    profile = profile_for(cfg, d)
    seed = derive_seed(cfg.seed, "refine", ep)
    goal = sample_goal(BenchConfig(seed=cfg.seed, world=cfg.world, goals=cfg.goals), "refine", ep)
    world = World(cfg.world, 1, CurriculumSpawner(CurriculumConfig(profile=profile), difficulty=d))
    ctrl = ERAController(ckpt)
    start_goal = float(np.linalg.norm(goal - np.asarray(cfg.world.start)))
    learner = _EpisodeLearner(ckpt, cfg, ctrl, ep, start_goal)
    actor = _TruthTap(ctrl, learner.truths) if cfg.label == "hindsight" else ctrl
    rec = run_episode(world, actor, seed, cfg.max_steps, cfg.events, goal=goal, on_step=learner)
    final = observe(world.state, cfg.events)
    z_final = np.zeros(ckpt.encoder.latent_dim, np.float32)
    if final.mask.any():
        from .encoder import encode

        z_final = encode(ckpt.encoder, final)[0]
    # transitions (z_t, a_t, z_{t+1}) of engaged decisions
    z_seq = np.array(learner.z + [z_final], dtype=np.float32)
    on = np.array(learner.engaged_dec)
    zt, at, zn = z_seq[:-1][on], np.array(learner.a, np.float32)[on], z_seq[1:][on]
    dyn = ckpt.dynamics
    r_phys = float(((zt @ dyn.psi.T + at @ dyn.gamma.T - zn) ** 2).sum(1).mean()) if len(zt) else None
    rewards = np.array(learner.reward)
    j_perf = float(rewards[on].mean()) if on.any() else None
    if len(zt):
        dim = ckpt.encoder.latent_dim
        wz = state.window_z if state.window_z.size else np.zeros((0, dim), np.float32)
        wzn = state.window_zn if state.window_zn.size else np.zeros((0, dim), np.float32)
        state.window_z = np.concatenate([wz, zt])[-cfg.psi_window:]
        state.window_a = np.concatenate([state.window_a, at])[-cfg.psi_window:]
        state.window_zn = np.concatenate([wzn, zn])[-cfg.psi_window:]
        if cfg.use_rphys:
            ckpt.dynamics = update_psi(dyn, state.window_z, state.window_a, state.window_zn, cfg.psi_ridge)
    outcomes = np.array(learner.outcome, np.int8)
    engaged = np.array(learner.engaged)
    n_eng = int(engaged.sum())

    def rate(kind: int) -> float | None:
        return float((outcomes[engaged] == kind).sum() / n_eng) if n_eng else None

    summary = {
        "episode": ep, "seed": seed, "profile": profile, "difficulty": d, "steps": rec.steps,
        "reached": int(rec.reached), "engaged_steps": n_eng, "success_rate": rate(SAFE),
        "collision_rate": rate(COLLISION), "warning_rate": rate(WARNING), "r_phys": r_phys, "j_perf": j_perf,
        "bank_size": len(ckpt.bank), "appended": learner.appended, "merged": learner.merged,
        "replaced": learner.replaced, "downweighted": learner.downweighted,
        "mean_reliability": float(ckpt.bank.reliability.mean()),
        "psi_max_singular_value": float(np.linalg.svd(ckpt.dynamics.psi.astype(np.float64), compute_uv=False).max()),
        "wall_s": time.perf_counter() - tic,
        "decision_ms_p50": float(np.percentile(rec.decision_s, 50) * 1e3) if rec.steps else None,
        "decision_ms_p99": float(np.percentile(rec.decision_s, 99) * 1e3) if rec.steps else None,
    }
    extras = None if cfg.mode == "paper" else {**learner.counts, "relabel_s": learner.relabel_s}
    log.write_episode(summary, learner.obs, final, np.array(learner.a), rewards, outcomes, extras)
    state.episodes_done += 1
    state.total_steps += rec.steps
    state.recent.append(summary["success_rate"] or 0.0)
    return summary


# -- the run ----------------------------------------------------------------------------------


def with_reliability_gate(ckpt: Checkpoint, cfg: RefineConfig) -> Checkpoint:
    """``ckpt`` whose ERA gates out candidates below ``cfg.reliability_gate`` (0: none, the paper's)."""
    ckpt.era = replace(ckpt.era, reliability_floor=float(cfg.reliability_gate))
    return ckpt


def checkpoint_name(ep: int) -> str:
    """``RUN/ep000``, ``RUN/ep100``, …: a run's checkpoint after ``ep`` episodes."""
    return f"ep{ep:03d}"


def save_run_checkpoint(run: Path, ckpt: Checkpoint, state: RefineState) -> Path:
    """``RUN/epNNN``: the checkpoint (its calibration refreshed for its own bank, as any saved
    checkpoint), the run state, and the calibration the run is flying with (so that a resumed run
    flies on exactly as an uninterrupted one)."""
    ckpt.meta = {**ckpt.meta, "refinement_episodes": state.episodes_done}
    extras = {STATE_FILE: state.save}
    if ckpt.calibration is not None:
        extras[FLIGHT_CALIBRATION_FILE] = ckpt.calibration.save
    return ckpt_io.save(ckpt, run / checkpoint_name(state.episodes_done), extras=extras)


def recalibrate(ckpt: Checkpoint, cfg: RefineConfig, episodes_done: int) -> None:
    """Every ``cfg.recalibrate_every`` episodes, the coverage calibration of the grown bank (same seed)."""
    if ckpt.calibration is not None and cfg.recalibrate_every and episodes_done % cfg.recalibrate_every == 0:
        ckpt.calibration = refreshed(ckpt.calibration, ckpt.bank, ckpt.dynamics, ckpt.tau, ckpt.era)


def _latest_checkpoint(run: Path) -> Path | None:
    found = sorted((p for p in run.glob("ep[0-9][0-9][0-9]*") if (p / "manifest.json").is_file()),
                   key=lambda p: int(p.name[2:]))
    return found[-1] if found else None


def refine(source: str | os.PathLike, cfg: RefineConfig, run_dir: str | os.PathLike,
           progress: bool = True) -> list[dict[str, Any]]:
    """Refine the checkpoint at ``source`` for ``cfg.episodes`` episodes into ``run_dir``, resuming
    from the run's last checkpoint if it has one. Returns every episode's summary."""
    from tqdm import tqdm

    run = check_output(run_dir, "refine")  # a new folder, or this kind of run (whose identity is checked below)
    run.mkdir(parents=True, exist_ok=True)
    for stale in run.glob(".ep*"):  # temporaries of a checkpoint write that was killed
        shutil.rmtree(stale, ignore_errors=True)
    source_manifest = read_manifest(source, ckpt_io.FORMAT, ckpt_io.VERSION, "checkpoint")
    identity = {"format": RUN_FORMAT, "version": RUN_VERSION, "config": to_dict(cfg),
                "source_files": source_manifest["files"]}
    run_json = run / "run.json"
    if run_json.is_file():
        existing = read_json(run_json, RUN_FORMAT, RUN_VERSION, "refinement run")
        existing.pop("sha256")
        # a run written before the levers existed ran the paper's algorithm: their fields at paper values
        paper = json.loads(json.dumps(to_dict(RefineConfig.paper())))
        existing["config"] = {**{f: paper[f] for f in REFINE_LEVERS}, **existing.get("config", {})}
        # a run written before recalibrate_every recalibrated at every checkpoint
        existing["config"].setdefault("recalibrate_every", existing["config"].get("save_every"))
        if existing != json.loads(json.dumps(identity)):
            raise InputError(f"{run}: holds a refinement run with another configuration or source checkpoint; "
                             "use a new --out directory")
    else:
        write_json(run_json, identity)
    latest = _latest_checkpoint(run)
    log = TransitionLog(run / "transitions.sqlite")
    try:
        if latest is None:
            ckpt = with_reliability_gate(ckpt_io.load(source), cfg)
            state = RefineState(window_z=np.zeros((0, ckpt.encoder.latent_dim), np.float32),
                                window_zn=np.zeros((0, ckpt.encoder.latent_dim), np.float32))
            log.truncate(0)
            save_run_checkpoint(run, ckpt, state)
        else:
            ckpt = ckpt_io.load(latest)
            state = RefineState.load(latest / STATE_FILE)
            if (latest / FLIGHT_CALIBRATION_FILE).is_file():  # the calibration the run was flying with
                ckpt.calibration = Calibration.load(latest / FLIGHT_CALIBRATION_FILE)
            log.truncate(state.episodes_done)
            log.verify()  # the episodes the resumed run keeps must be intact
        bar = tqdm(total=cfg.episodes, initial=state.episodes_done, desc="refine", unit="episode",
                   disable=not progress, dynamic_ncols=True)
        written = False  # the training outputs of the finished episodes (written at every checkpoint)
        while state.episodes_done < cfg.episodes:
            s = refine_episode(ckpt, cfg, state, log)
            recalibrate(ckpt, cfg, state.episodes_done)
            bar.update()
            bar.set_postfix(d=f"{s['difficulty']:.2f}", success=f"{s['success_rate'] or 0:.2f}", bank=s["bank_size"])
            written = False
            if state.episodes_done % cfg.save_every == 0 or state.episodes_done == cfg.episodes:
                save_run_checkpoint(run, ckpt, state)
                write_training_outputs(log.episodes(), run)
                written = True
        bar.close()
        episodes = log.episodes()
        if not written:
            write_training_outputs(episodes, run)
        return episodes
    finally:
        log.close()


# -- outputs ------------------------------------------------------------------------------------

TRAINING_COLUMNS = ("episode", "profile", "difficulty", "steps", "reached", "engaged_steps", "success_rate",
                    "collision_rate", "warning_rate", "r_phys", "j_perf", "bank_size", "appended", "merged",
                    "replaced", "downweighted", "mean_reliability", "psi_max_singular_value")


def write_training_outputs(episodes: list[dict[str, Any]], run: Path) -> None:
    """``training.csv`` and the paper's Fig. 2 (``training_dynamics.png``)."""
    buf = io.StringIO()
    levers = [c for c in LEVER_COUNTERS if any(c in e for e in episodes)]  # none in paper mode (timings: the log)
    w = csv.DictWriter(buf, fieldnames=[*TRAINING_COLUMNS, *levers], extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(episodes)
    write_text(run / "training.csv", buf.getvalue())
    if not episodes:
        return
    from .io import pyplot

    plt = pyplot()

    ep = [e["episode"] for e in episodes]
    val = lambda k: [np.nan if e[k] is None else e[k] for e in episodes]  # noqa: E731
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 3.8))
    lines = a1.plot(ep, val("r_phys"), label="R_phys")
    a1.set_xlabel("refinement episode (count)")
    a1.set_ylabel("R_phys: one-step latent error (latent units²)")
    a1b = a1.twinx()
    lines += a1b.plot(ep, val("j_perf"), color="tab:orange", label="J_perf")
    a1b.set_ylabel("J_perf: mean reward per retrieving step (reward units)")
    a1.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="upper right")
    a1.set_title("online refinement terms")
    for k, c in (("success_rate", "tab:green"), ("collision_rate", "tab:red"), ("warning_rate", "tab:orange")):
        a2.plot(ep, val(k), color=c, label=k.replace("_rate", ""))
    a2.plot(ep, val("difficulty"), color="gray", ls="--", label="difficulty")
    a2.set_xlabel("refinement episode (count)")
    a2.set_ylabel("share of engaged steps; difficulty (0–1)")
    a2.set_ylim(0, 1)
    a2.legend(fontsize=8, loc="upper right")
    a2.set_title("episode rates under the curriculum")
    fig.suptitle("online refinement: training dynamics", fontsize=10)
    fig.tight_layout()
    save_figure(fig, run / "training_dynamics.png", dpi=110)
