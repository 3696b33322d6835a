"""``era explain``: why ERA did what it did, on chosen steps of a benchmark episode.

Runs one seeded benchmark episode with the ERA controller, keeps every decision's trace, and
for the chosen steps prints the retrieved entries (provenance, distance, weight, ΔV,
accept/reject, cluster) and draws the scene from the ego's point of view: intruders, the
candidate maneuvers coloured by cluster, the nominal velocity and the executed command.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .bench.protocol import make_episode
from .config import BenchConfig
from .controllers.base import Controller
from .errors import InputError
from .events import REL_POS, REL_VEL, TYPE
from .io import save_figure, write_json
from .rollout import EpisodeRecord, run_episode

TYPE_NAMES = {0: "drone", 1: "bird", 2: "static"}


@dataclass(frozen=True)
class Explanation:
    record: EpisodeRecord
    steps: list[int]

    def step(self, t: int) -> dict[str, Any]:
        """The trace of step ``t`` with its events and outcome."""
        obs = self.record.observations[t]
        events = [{"type": TYPE_NAMES[int(e[TYPE])], "rel_pos": e[REL_POS].tolist(), "rel_vel": e[REL_VEL].tolist()}
                  for e in obs.events[0][obs.mask[0]]]
        return {"step": t, "outcome": ["safe", "warning", "collision"][int(self.record.outcome[t])],
                "min_surface_distance": float(self.record.min_surface[t]), "events": events,
                "trace": self.record.traces[t]}


def choose_steps(rec: EpisodeRecord, n: int) -> list[int]:
    """Informative steps: the closest call, the decisions with the most clusters, and fallbacks;
    then engaged steps spread over the episode."""
    engaged = [t for t in range(rec.steps) if rec.traces[t].get("engaged")]
    if not engaged:
        return []
    picks: list[int] = [min(engaged, key=lambda t: rec.min_surface[t])]
    n_clusters = {t: len({c["cluster"] for c in rec.traces[t]["candidates"] if c["accepted"]}) for t in engaged}
    picks += sorted(engaged, key=lambda t: (-n_clusters[t], t))[:1]
    picks += [t for t in engaged if rec.traces[t].get("fallback")][:1]
    picks += [engaged[int(i)] for i in np.linspace(0, len(engaged) - 1, n)]
    out: list[int] = []
    for t in picks:
        if t not in out:
            out.append(t)
    return sorted(out[:n])


def explain_episode(controller: Controller, cfg: BenchConfig, block: str = "medium", index: int = 0,
                    steps: list[int] | None = None, n_steps: int = 3) -> Explanation:
    """Run episode ``index`` of ``block`` keeping every trace; pick ``steps`` (or ``n_steps`` of them)."""
    world, seed, kwargs = make_episode(cfg, block, index)
    rec = run_episode(world, controller, seed, keep_observations=True, keep_traces=True, **kwargs)
    if steps:
        bad = [t for t in steps if not 0 <= t < rec.steps]
        if bad:
            raise InputError(f"steps: {bad} outside the episode's {rec.steps} steps")
        chosen = sorted(set(steps))
    else:
        chosen = choose_steps(rec, n_steps)
    return Explanation(rec, chosen)


def format_step(item: dict[str, Any]) -> str:
    """A readable account of one decision."""
    tr = item["trace"]
    lines = [f"step {item['step']}: {item['outcome']} (min surface distance {item['min_surface_distance']:.2f} m), "
             f"{len(item['events'])} event(s)"]
    for e in item["events"]:
        lines.append(f"    {e['type']:<6} at {np.round(e['rel_pos'], 2).tolist()} m, rel. velocity "
                     f"{np.round(e['rel_vel'], 2).tolist()} m/s")
    if not tr.get("engaged"):
        lines.append("    no event: nominal velocity, no retrieval")
    else:
        lines.append(f"    latent energy ‖z‖² = {tr['latent_energy']:.4f}; chosen cluster {tr['chosen_cluster']}"
                     + ("; FALLBACK to the nearest entry (every candidate raised the energy)" if tr["fallback"] else ""))
        lines.append("    rank  entry    source  ep   step   d²       weight  ΔV        accepted cluster action (m/s)")
        for r, c in enumerate(tr["candidates"]):
            lines.append(f"    {r:<4}  {c['index']:<7}  {c['source']:<6}  {c['episode']:<3}  {c['step']:<5}  "
                         f"{c['distance']:<7.4f}  {c['weight']:<6.3f}  {c['delta_v']:<+9.5f} {str(c['accepted']):<8} "
                         f"{c['cluster']:<7} {np.round(c['action'], 2).tolist()}")
    lines.append(f"    residual {np.round(tr['residual'], 2).tolist()} + nominal {np.round(tr['nominal'], 2).tolist()}"
                 f" -> command {np.round(tr['command'], 2).tolist()} m/s")
    return "\n".join(lines)


def plot_explanation(ex: Explanation, path: str | os.PathLike) -> Path:
    """One top-down panel per chosen step, in the ego's frame (x, y)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    n = max(1, len(ex.steps))
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 4.6), squeeze=False)
    colours = plt.get_cmap("tab10")
    for ax, t in zip(axes[0], ex.steps):
        item = ex.step(t)
        tr = item["trace"]
        ax.add_patch(Circle((0, 0), 0.25, color="black"))
        for e in item["events"]:
            p, v = np.array(e["rel_pos"]), np.array(e["rel_vel"])
            r = 0.15 if e["type"] == "bird" else 0.30
            ax.add_patch(Circle((p[0], p[1]), r, color={"drone": "tab:red", "bird": "tab:orange", "static": "gray"}[e["type"]]))
            ax.arrow(p[0], p[1], v[0] * 0.3, v[1] * 0.3, width=0.02, color="tab:red", alpha=0.5)
        for c in tr.get("candidates", []):
            a = np.array(c["action"])
            style = dict(color=colours(c["cluster"] % 10) if c["accepted"] else "lightgray",
                         ls="-" if c["accepted"] else "--", lw=1 + 4 * c["weight"])
            ax.plot([0, a[0]], [0, a[1]], **style)
        nom, cmd = np.array(tr["nominal"]), np.array(tr["command"])
        ax.annotate("", xy=nom[:2], xytext=(0, 0), arrowprops=dict(arrowstyle="->", color="tab:green", lw=2))
        ax.annotate("", xy=cmd[:2], xytext=(0, 0), arrowprops=dict(arrowstyle="->", color="black", lw=2))
        ax.set_title(f"step {t}: {item['outcome']}" + (" (fallback)" if tr.get("fallback") else ""), fontsize=10)
        ax.set_aspect("equal")
        lim = 5.5
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_xlabel("x rel. ego (m) / action (m/s)")
    axes[0][0].set_ylabel("y rel. ego (m) / action (m/s)")
    fig.suptitle("ERA decisions: candidates by cluster (grey dashed: rejected), green nominal, black command",
                 fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def write_explanation(ex: Explanation, out_dir: str | os.PathLike, meta: dict[str, Any]) -> str:
    """``explain.json``, ``explain.png``; returns the printed text."""
    out = Path(out_dir)
    items = [ex.step(t) for t in ex.steps]
    write_json(out / "explain.json", {"format": "era-explain", "version": 1, "meta": meta,
                                      "episode": {"reached": ex.record.reached, "steps": ex.record.steps},
                                      "steps": items})
    plot_explanation(ex, out / "explain.png")
    return "\n\n".join(format_step(i) for i in items)
