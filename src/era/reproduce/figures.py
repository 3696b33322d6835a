"""The paper's figures drawn from our runs: bank scaling (Fig. 4), trajectories (Figs. 5, 7),
distance to intruders (Fig. 6) and trajectory-quality box plots (Figs. 5, 8)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from era.artifacts.plots import pyplot, save_figure
from era.world.config import WorldConfig
from era.world.rollout import EpisodeRecord

#: The four trajectory-quality metrics of Figs. 5 and 8 (goal-reached episodes only).
QUALITY = (("goal_projection_efficiency", "goal-projection efficiency (↑)"),
           ("excess_path_ratio", "excess path ratio (↓)"),
           ("mean_jerk", "mean jerk, m/s³ (↓)"),
           ("mean_abs_curvature", "mean |curvature|, 1/m (↓)"))


def plot_bank_scaling(rows: list[dict[str, Any]], path: str | os.PathLike) -> Path:
    """Fig. 4: success rate, average steps and reaction time against bank size, per block."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for block in dict.fromkeys(r["block"] for r in rows):
        br = sorted((r for r in rows if r["block"] == block), key=lambda r: r["bank_size"] or 0)
        size = [r["bank_size"] for r in br]
        for ax, key in zip(axes, ("success_rate", "avg_steps", "reaction_time_ms")):
            ax.plot(size, [np.nan if r[key] is None else r[key] for r in br], marker="o", label=block)
        for r in br:
            axes[0].annotate(f"ep{r['refinement_episodes']}", (r["bank_size"], r["success_rate"] or 0), fontsize=7,
                             textcoords="offset points", xytext=(2, 3))
    for ax, title, unit in zip(axes, ("(A) success rate (safe engaged steps)", "(B) average steps", "(C) reaction time (ms)"),
                               ("success rate (0–1)", "steps per episode (count)", "decision time (ms)")):
        ax.set_title(title)
        ax.set_xlabel("knowledge-bank size (entries)")
        ax.set_ylabel(unit)
        ax.legend(fontsize=8)
    fig.suptitle("bank scaling over refinement", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_trajectories(records: dict[str, EpisodeRecord], path: str | os.PathLike, title: str) -> Path:
    """Figs. 5 / 7: the 3D paths of several methods on the same episode (start, ends, goal)."""
    plt = pyplot()
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d")
    first = next(iter(records.values()))
    for label, rec in records.items():
        p = rec.positions
        ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.4, label=f"{label} ({'goal' if rec.reached else 'no goal'}, {rec.steps} steps)")
        ax.scatter(*p[-1], s=18)
    ax.scatter(*first.start, color="black", marker="^", s=40, label="start")
    ax.scatter(*first.goal, color="gold", edgecolor="black", marker="*", s=140, label="goal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_distances(records: dict[str, EpisodeRecord], path: str | os.PathLike, title: str,
                   world: WorldConfig = WorldConfig()) -> Path:
    """Fig. 6: minimum centre distance and surface clearance to the intruders, one panel per method
    (steps of ``world.dt``, the warning line at ``world.warning_distance``)."""
    plt = pyplot()
    n = len(records)
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.9 * n + 0.6), sharex=True, squeeze=False)
    for ax, (label, rec) in zip(axes[:, 0], records.items()):
        t = np.arange(rec.steps)
        ax.plot(t, np.where(np.isfinite(rec.min_centre), rec.min_centre, np.nan), lw=0.9, label="centre")
        ax.plot(t, np.where(np.isfinite(rec.min_surface), rec.min_surface, np.nan), lw=0.9, label="surface")
        ax.axhline(0.0, color="black", ls="--", lw=0.8)
        ax.axhline(world.warning_distance, color="gray", ls=":", lw=0.8)
        ax.set_ylabel(f"{label}\n(m)", fontsize=8)
        ax.set_ylim(-0.5, 12)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[0, 0].set_title(f"distance to the nearest intruder, {title} (0 m: collision, "
                       f"{world.warning_distance:g} m: warning)", fontsize=9)
    axes[-1, 0].set_xlabel(f"step (dt = {world.dt:g} s)")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_quality_boxes(episodes: list[dict[str, Any]], labels: list[str], block: str, path: str | os.PathLike) -> Path:
    """Figs. 5 / 8: box plots of the four quality metrics over goal-reached episodes of ``block``."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.6))
    for ax, (key, name) in zip(axes, QUALITY):
        data = [[e[key] for e in episodes if e["method"] == m and e["block"] == block and e["reached"]
                 and e[key] is not None] for m in labels]
        ax.boxplot([d if d else [np.nan] for d in data], tick_labels=labels, showfliers=True)
        for i, d in enumerate(data):
            ax.text(i + 1, ax.get_ylim()[1], f"n={len(d)}", ha="center", va="top", fontsize=7)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("method")
        ax.set_ylabel({"goal_projection_efficiency": "efficiency (dimensionless, ≤ 1)",
                       "excess_path_ratio": "excess path (dimensionless)", "mean_jerk": "jerk (m/s³)",
                       "mean_abs_curvature": "curvature (1/m)"}.get(key, name))
        ax.tick_params(axis="x", labelrotation=30, labelsize=7)
    fig.suptitle(f"trajectory quality, {block} block, goal-reached episodes only", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)
