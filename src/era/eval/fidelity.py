"""``era fidelity``: does ERA's retrieved residual reproduce its teacher's on held-out teacher flights?

For each block, ``episodes`` teacher episodes are flown under the block's curriculum profile on
names that no data set, benchmark or refinement episode uses (``"fidelity/BLOCK"``: episode ``i``
has seed ``derive_seed(seed, "fidelity/BLOCK", i)`` and the goal
`era.world.goals.sample_goal` draws for that name), so none of their states is in a bank.
At every state the teacher visited with an intruder in its event list (the benchmark's engaged
steps), ERA decides on the very same observation, and its residual is compared with the teacher's
``a* = v_teacher − v_nominal``:

* ``retrieved``: the fused retrieved residual (the coverage fallback switched off);
* ``flown``: the residual ERA would fly (the checkpoint's own settings, fallback included).

Per block: the mean cosine similarity (over states where both residuals are longer than
``1e-6`` m/s; their count is given), the mean and median error ``‖a − a*‖`` (m/s), the share of
states where the coverage fallback would fly and the mean confidence, and the retrieved residual's
cosine and error by confidence quintile and on either side of the calibrated threshold (the
check that fidelity is worse where confidence is low).
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from era.artifacts.io import write_json, write_text
from era.artifacts.plots import pyplot, save_figure
from era.controllers.era import coverage_teacher
from era.parallel import parallel_map
from era.retrieval.checkpoint import Checkpoint
from era.retrieval.decide import decide
from era.seeding import derive_seed
from era.train.config import DatasetConfig
from era.train.dataset import make_teacher
from era.world.actions import nominal_velocity
from era.world.events import Observation
from era.world.goals import sample_goal
from era.world.rollout import run_episode
from era.world.sim import World
from era.world.spawners.config import CurriculumConfig
from era.world.spawners.curriculum import CurriculumSpawner

FORMAT, VERSION = "era-fidelity", 1
_EPS = 1e-6


def episode_name(block: str) -> str:
    """The name held-out fidelity episodes of ``block`` are derived under."""
    return f"fidelity/{block}"


def stack(observations: list[Observation]) -> Observation:
    """Observations (any batch sizes, any list widths) as one padded batch."""
    K = max((o.mask.shape[1] for o in observations), default=0)
    pad = lambda a, fill: np.concatenate([a, np.full((a.shape[0], K - a.shape[1], *a.shape[2:]), fill, a.dtype)], 1)  # noqa: E731
    return Observation(np.concatenate([pad(o.events, 0.0) for o in observations]),
                       np.concatenate([pad(o.mask, False) for o in observations]),
                       np.concatenate([o.ego_velocity for o in observations]),
                       np.concatenate([o.goal_delta for o in observations]))


def _teacher_task(args: tuple[str, int, int, int, str]) -> dict[str, Any]:
    """One held-out teacher flight: its engaged observations and the teacher's residuals there."""
    block, index, seed, max_steps, teacher_name = args
    cfg = DatasetConfig(teacher=teacher_name)
    name = episode_name(block)
    world = World(cfg.world, 1, CurriculumSpawner(CurriculumConfig(profile=block)))
    goal = sample_goal(cfg.goals, cfg.world, seed, name, index)
    teacher, nominal = make_teacher(cfg)
    rec = run_episode(world, teacher, derive_seed(seed, name, index), max_steps, cfg.events, goal=goal,
                      keep_observations=True)
    engaged = np.array([bool(o.intruder_mask.any()) for o in rec.observations], dtype=bool)
    obs = [o for o, e in zip(rec.observations, engaged) if e]
    gd = np.stack([o.goal_delta[0] for o in obs]) if obs else np.zeros((0, 3))
    return {"observations": obs, "residual": rec.commands[engaged] - nominal_velocity(gd, nominal),
            "reached": rec.reached, "steps": rec.steps}


def _cosine(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    ok = (na > _EPS) & (nb > _EPS)
    return np.einsum("nk,nk->n", a, b) / np.maximum(na * nb, 1e-300), ok


def _agreement(a: np.ndarray, target: np.ndarray) -> dict[str, Any]:
    if not len(a):
        return {"states": 0, "cosine_states": 0, "mean_cosine": None, "mean_error": None, "median_error": None}
    cos, ok = _cosine(a, target)
    err = np.linalg.norm(a - target, axis=1)
    return {"states": int(len(a)), "cosine_states": int(ok.sum()),
            "mean_cosine": float(cos[ok].mean()) if ok.any() else None,
            "mean_error": float(err.mean()), "median_error": float(np.median(err))}


def _decide_all(ckpt: Checkpoint, cfg, obs: Observation, chunk: int = 2048):
    teacher = coverage_teacher(cfg)
    parts = [decide(ckpt, cfg, Observation(obs.events[s:s + chunk], obs.mask[s:s + chunk],
                                           obs.ego_velocity[s:s + chunk], obs.goal_delta[s:s + chunk]),
                    teacher=teacher)
             for s in range(0, obs.batch_size, chunk)]
    residual = np.concatenate([p.residual for p in parts]) if parts else np.zeros((0, 3))
    conf = None
    if parts and all(p.confidence is not None for p in parts):
        conf = np.concatenate([p.confidence for p in parts])
    cover = np.concatenate([p.coverage_fallback for p in parts]) if parts else np.zeros(0, bool)
    return residual, conf, cover


def measure_fidelity(ckpt: Checkpoint, blocks: tuple[str, ...] = ("medium", "extreme"), episodes: int = 5,
                     seed: int = 0, max_steps: int = 2000, teacher: str = "vpf", workers: int = 0,
                     progress: bool = False) -> dict[str, Any]:
    """The fidelity report (see the module docstring) of ``ckpt`` against ``teacher`` on held-out flights."""
    tasks = [(b, i, seed, max_steps, teacher) for b in blocks for i in range(episodes)]
    flights = parallel_map(_teacher_task, tasks, workers, desc="held-out teacher episodes", progress=progress)
    cal = ckpt.calibration
    out: dict[str, Any] = {"format": FORMAT, "version": VERSION, "teacher": teacher, "seed": seed,
                           "episodes": episodes, "max_steps": max_steps, "bank_size": len(ckpt.bank),
                           "threshold": None if cal is None else cal.threshold, "blocks": {}}
    retrieval_cfg = replace(ckpt.era, confidence_fallback=False)
    for b in blocks:
        fl = [f for (bb, *_), f in zip(tasks, flights) if bb == b]
        obs_list = [o for f in fl for o in f["observations"]]
        target = np.concatenate([f["residual"] for f in fl]) if fl else np.zeros((0, 3))
        row: dict[str, Any] = {"teacher_goal_reach": float(np.mean([f["reached"] for f in fl])),
                               "teacher_steps": int(sum(f["steps"] for f in fl))}
        if not obs_list:
            out["blocks"][b] = {**row, "retrieved": _agreement(np.zeros((0, 3)), target)}
            continue
        obs = stack(obs_list)
        retrieved, conf, _ = _decide_all(ckpt, retrieval_cfg, obs)
        flown, _, cover = _decide_all(ckpt, ckpt.era, obs)
        row.update(retrieved=_agreement(retrieved, target), flown=_agreement(flown, target),
                   coverage_fallback_share=float(cover.mean()),
                   mean_confidence=None if conf is None else float(conf.mean()))
        if conf is not None:
            edges = np.quantile(conf, np.linspace(0, 1, 6))
            bins = np.clip(np.searchsorted(edges, conf, side="right") - 1, 0, 4)
            row["by_confidence_quintile"] = [
                {"confidence_low": float(edges[q]), "confidence_high": float(edges[q + 1]),
                 **_agreement(retrieved[bins == q], target[bins == q])} for q in range(5)]
            low = conf < cal.threshold
            row["below_threshold"] = _agreement(retrieved[low], target[low])
            row["above_threshold"] = _agreement(retrieved[~low], target[~low])
        out["blocks"][b] = row
    return out


def format_fidelity(report: dict[str, Any]) -> str:
    """The printed report: per block, the retrieved and flown residuals' agreement with the teacher."""
    f = lambda x, spec=".3f": "-" if x is None else format(x, spec)  # noqa: E731
    lines = [f"fidelity against the {report['teacher']} teacher on held-out flights ({report['episodes']} per block, "
             f"seed {report['seed']}); bank {report['bank_size']}, threshold {f(report['threshold'])}"]
    for b, r in report["blocks"].items():
        ret, flown = r["retrieved"], r.get("flown", {})
        lines.append(f"  {b}: {ret['states']} engaged teacher states; retrieved residual: mean cosine "
                     f"{f(ret['mean_cosine'])}, mean error {f(ret['mean_error'])} m/s (median {f(ret['median_error'])}); "
                     f"flown (with fallback): cosine {f(flown.get('mean_cosine'))}, error {f(flown.get('mean_error'))} m/s; "
                     f"fallback share {f(r.get('coverage_fallback_share'))}, mean confidence {f(r.get('mean_confidence'))}")
        if "below_threshold" in r:
            lo, hi = r["below_threshold"], r["above_threshold"]
            lines.append(f"    below the threshold ({lo['states']} states): cosine {f(lo['mean_cosine'])}, error "
                         f"{f(lo['mean_error'])} m/s; above ({hi['states']}): cosine {f(hi['mean_cosine'])}, error "
                         f"{f(hi['mean_error'])} m/s")
    return "\n".join(lines)


def write_fidelity(report: dict[str, Any], out: str | os.PathLike) -> None:
    """``fidelity.json``, ``fidelity.txt`` and ``fidelity.png`` (error and cosine by confidence quintile)."""
    plt = pyplot()
    out = Path(out)
    write_json(out / "fidelity.json", report)
    write_text(out / "fidelity.txt", format_fidelity(report) + "\n")
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    plotted = False
    for b, r in report["blocks"].items():
        qs = r.get("by_confidence_quintile")
        if not qs:
            continue
        mid = [(q["confidence_low"] + q["confidence_high"]) / 2 for q in qs]
        axes[0].plot(mid, [q["mean_error"] for q in qs], marker="o", label=b)
        axes[1].plot(mid, [q["mean_cosine"] for q in qs], marker="o", label=b)
        plotted = True
    for ax, ylabel in zip(axes, ("mean error ‖a_ERA − a_teacher‖ (m/s)", "mean cosine(a_ERA, a_teacher)")):
        if report["threshold"] is not None:
            ax.axvline(report["threshold"], color="grey", linestyle="--", label="fallback threshold")
        ax.set_xlabel("decision confidence (quintile midpoint, 0–1)")
        ax.set_ylabel(ylabel)
        if plotted:
            ax.legend()
    fig.suptitle(f"Retrieved residual vs the {report['teacher']} teacher on held-out flights, by confidence",
                 fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / "fidelity.png")
