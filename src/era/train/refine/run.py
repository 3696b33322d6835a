"""Online refinement (the paper's Algorithm 1, lines 9–10): ERA improves itself while it flies.

Episodes run under the adversarial curriculum with the ERA controller acting. Online, after
every step: the entries that shaped a warning or collision decision lose reliability; an
executed ``(z, a)`` whose next ``H`` outcomes were safe joins the bank (near-duplicates are
merged). After every episode: ``Ψ`` is refit on recent observed transitions with ``Γ`` fixed
and its spectrum clamped (unless the ``R_phys`` term is switched off); the episode's
transitions and summary are committed to the SQLite log in one transaction. The encoder never
changes. Every ``save_every`` episodes a full checkpoint (``RUN/ep100`` …) is written
atomically, with the refinement state inside, so a killed run resumes from the last one and
reproduces the uninterrupted run exactly (:mod:`era.train.refine.state`). The per-step updates are
:mod:`era.train.refine.learner`'s, the schedule :mod:`era.train.curriculum`'s, the episode's rates
:mod:`era.eval.metrics`'s, the curves :mod:`era.train.refine.outputs`'.

That is the paper's algorithm (``RefineConfig.paper()``, the field defaults). Our levers
(``RefineConfig.improved()``), each a field that is off in the paper's mode:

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
  so candidates below it are gated out before the softmax (:mod:`era.retrieval.decide`).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from typing import Any

import numpy as np

from era.artifacts.io import read_json, read_manifest, write_json
from era.artifacts.outputs import check_output
from era.artifacts.translog import TransitionLog
from era.config import to_dict
from era.controllers.era import ERAController
from era.errors import InputError
from era.eval.metrics import step_rates
from era.forecast.config import forecast_config
from era.retrieval import checkpoint as ckpt_io
from era.retrieval.checkpoint import Checkpoint
from era.retrieval.dynamics import update_psi
from era.retrieval.encoder import encode
from era.seeding import derive_seed
from era.train.curriculum import difficulty, profile_for
from era.train.refine.config import REFINE_LEVERS, RefineConfig
from era.train.refine.learner import EpisodeLearner as _EpisodeLearner  # a module global: tests fly their own learner
from era.train.refine.learner import TruthTap, verification_rates
from era.train.refine.outputs import write_training_outputs
from era.train.refine.state import RefineState, recalibrate, save_run_checkpoint, start_or_resume
from era.world.events import observe
from era.world.goals import sample_goal
from era.world.rollout import run_episode
from era.world.sim import World
from era.world.spawners.config import CurriculumConfig
from era.world.spawners.curriculum import CurriculumSpawner

RUN_FORMAT, RUN_VERSION = "era-refine-run", 2  # 2: run.json carries its content hash


def refine_episode(ckpt: Checkpoint, cfg: RefineConfig, state: RefineState, log: TransitionLog) -> dict[str, Any]:
    """Run refinement episode ``state.episodes_done``, update the model and the state, log it."""
    tic = time.perf_counter()
    ep = state.episodes_done
    d = difficulty(cfg, state.total_steps, state.recent_success(cfg.recent_window))
    profile = profile_for(cfg, d)
    seed = derive_seed(cfg.seed, "refine", ep)
    goal = sample_goal(cfg.goals, cfg.world, cfg.seed, "refine", ep)
    world = World(cfg.world, 1, CurriculumSpawner(CurriculumConfig(profile=profile), difficulty=d))
    ctrl = ERAController(ckpt, world=cfg.world, events=cfg.events, world_model=forecast_config(cfg.forecast))
    start_goal = float(np.linalg.norm(goal - np.asarray(cfg.world.start)))
    learner = _EpisodeLearner(ckpt, cfg, ctrl, ep, start_goal)
    actor = TruthTap(ctrl, learner.truths) if cfg.label == "hindsight" else ctrl
    rec = run_episode(world, actor, seed, cfg.max_steps, cfg.events, goal=goal, on_step=learner)
    final = observe(world.state, cfg.events)
    z_final = np.zeros(ckpt.encoder.latent_dim, np.float32)
    if final.mask.any():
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
    engaged = np.array(learner.engaged, dtype=bool)
    summary = {
        "episode": ep, "seed": seed, "profile": profile, "difficulty": d, "steps": rec.steps,
        "reached": int(rec.reached), "engaged_steps": int(engaged.sum()), **step_rates(outcomes, engaged),
        "r_phys": r_phys, "j_perf": j_perf,
        "bank_size": len(ckpt.bank), "appended": learner.appended, "merged": learner.merged,
        "replaced": learner.replaced, "downweighted": learner.downweighted,
        "mean_reliability": float(ckpt.bank.reliability.mean()),
        "psi_max_singular_value": float(np.linalg.svd(ckpt.dynamics.psi.astype(np.float64), compute_uv=False).max()),
        "wall_s": time.perf_counter() - tic,
        "decision_ms_p50": float(np.percentile(rec.decision_s, 50) * 1e3) if rec.steps else None,
        "decision_ms_p99": float(np.percentile(rec.decision_s, 99) * 1e3) if rec.steps else None,
    }
    extras = None  # the paper's refinement of the paper's ERA logs no extras
    if cfg.mode != "paper" or ctrl.config.verify:
        extras = {**learner.counts, "relabel_s": learner.relabel_s, **verification_rates(learner.counts)}
    log.write_episode(summary, learner.obs, final, np.array(learner.a), rewards, outcomes, extras)
    state.episodes_done += 1
    state.total_steps += rec.steps
    state.recent.append(summary["success_rate"] or 0.0)
    return summary


def refine(source: str | os.PathLike, cfg: RefineConfig, run_dir: str | os.PathLike,
           progress: bool = True) -> list[dict[str, Any]]:
    """Refine the checkpoint at ``source`` for ``cfg.episodes`` episodes into ``run_dir``, resuming
    from the run's last checkpoint if it has one. Returns every episode's summary."""
    from tqdm import tqdm  # a third-party progress bar, loaded when a run starts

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
    log = TransitionLog(run / "transitions.sqlite")
    try:
        ckpt, state = start_or_resume(source, cfg, run, log)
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
