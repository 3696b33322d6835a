"""``era explain``: why ERA did what it did, on the steps of an episode where something happened.

Runs one seeded benchmark episode (or a user-written scenario) with the ERA controller and
records it (:mod:`era.eval.recording`). For the chosen steps it prints the retrieved entries
(provenance, distance, the retrieval weight, the weight *after the filter* renormalised over
the candidates the fused action used, ΔV, accept/reject, cluster) and draws each scene in the
ego's frame from above and from the side: intruders at their true radius, the ground, the
candidate maneuvers coloured by cluster, the nominal velocity and the executed command.

Default steps are the moments where something happened, ranked: a collision, a warning, a
forced nearest (every candidate raised the energy), a filter rejection; one step per moment (a run
of warning steps is one moment, shown at its closest call), and engaged steps spread over the
episode fill in when fewer happened. The recording and a replay page (``replay.html``) of the
explained episode are written beside ``explain.json`` and ``explain.png``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from era.artifacts.io import write_json
from era.artifacts.plots import pyplot, save_figure
from era.codes import COLLISION, INTRUDER_TYPES, SURFACE_TYPES, WARNING
from era.controllers.base import Controller
from era.errors import InputError
from era.eval.config import BenchConfig
from era.eval.protocol import make_episode
from era.eval.recording import Recording, candidates, record_episode
from era.eval.replay.page import write_page
from era.world.config import WorldConfig
from era.world.events import REL_POS, REL_VEL, TYPE
from era.world.rollout import EpisodeRecord

#: Event type code -> name, for every type an event can have (intruders and planes).
TYPE_NAMES = {code: name for name, code in {**INTRUDER_TYPES, **SURFACE_TYPES}.items()}
OUTCOMES = ("safe", "warning", "collision")
#: Why a step is chosen, most telling first.
REASONS = ("collision", "warning", "forced-nearest", "rejection")
RECORDING_FILE = "recording.npz"


@dataclass(frozen=True)
class Explanation:
    record: EpisodeRecord
    steps: list[int]
    recording: Recording | None = None
    reasons: dict[int, list[str]] | None = None
    """Per chosen step, what happened there (``REASONS``; empty: chosen to fill in)."""

    def step(self, t: int) -> dict[str, Any]:
        """The trace of step ``t`` with its events, outcome and why it was chosen."""
        obs = self.record.observations[t]
        events = [{"type": TYPE_NAMES.get(int(e[TYPE]), f"type {int(e[TYPE])}"), "rel_pos": e[REL_POS].tolist(),
                   "rel_vel": e[REL_VEL].tolist()} for e in obs.events[0][obs.mask[0]]]
        return {"step": t, "outcome": OUTCOMES[int(self.record.outcome[t])],
                "min_surface_distance": float(self.record.min_surface[t]), "events": events,
                "why": list((self.reasons or {}).get(t, [])), "trace": self.record.traces[t]}


def step_reasons(rec: EpisodeRecord) -> list[list[str]]:
    """What happened at each step: a collision or warning after it, a forced nearest, a filter rejection."""
    out = []
    for t in range(rec.steps):
        tr = rec.traces[t] if t < len(rec.traces) else {}
        why = []
        if rec.outcome[t] == COLLISION:
            why.append("collision")
        elif rec.outcome[t] == WARNING:
            why.append("warning")
        if tr.get("forced_nearest"):
            why.append("forced-nearest")
        elif any(not c.get("accepted", True) for c in candidates(tr)):
            why.append("rejection")
        out.append(why)
    return out


def choose_steps(rec: EpisodeRecord, n: int) -> list[int]:
    """Up to ``n`` steps where something happened, one per moment, most telling first.

    A moment is a run of consecutive steps with the same most telling reason; it is shown at
    its closest call (smallest surface distance) and ranked by its reason (``REASONS``), then
    by that distance. The best moment of each kind comes first (a collision, a warning, a
    forced nearest, a rejection), then the rest by rank; fewer moments than ``n`` are filled in with
    engaged steps spread over the episode. Returned in time order.
    """
    reasons = step_reasons(rec)
    top = [min((REASONS.index(r) for r in why), default=len(REASONS)) for why in reasons]
    moments: list[tuple[int, float, int]] = []  # (rank, distance, step)
    t = 0
    while t < rec.steps:
        if top[t] == len(REASONS):
            t += 1
            continue
        end = t
        while end + 1 < rec.steps and top[end + 1] == top[t]:
            end += 1
        best = t + int(np.argmin(rec.min_surface[t : end + 1]))
        moments.append((top[t], float(rec.min_surface[best]), best))
        t = end + 1
    ranked = sorted(moments)
    firsts = [next(m for m in ranked if m[0] == r) for r in sorted({m[0] for m in ranked})]  # one of each kind first
    picks = [s for _, _, s in (firsts + [m for m in ranked if m not in firsts])[:n]]
    engaged = [t for t in range(rec.steps) if rec.traces[t].get("engaged")]
    if len(picks) < n and engaged:
        for i in np.linspace(0, len(engaged) - 1, n):
            if len(picks) >= n:
                break
            if engaged[int(i)] not in picks:
                picks.append(engaged[int(i)])
    return sorted(picks)


def explain_episode(controller: Controller, cfg: BenchConfig, block: str = "medium", index: int = 0,
                    steps: list[int] | None = None, n_steps: int = 3, scenario: Any = None) -> Explanation:
    """Run episode ``index`` of ``block`` (or of ``scenario``) recording everything; pick
    ``steps`` (or ``n_steps`` of them)."""
    label = f"scenario:{scenario.name}" if scenario is not None else block
    world, seed, kwargs = make_episode(cfg, label, index, scenario)
    meta = {"method": controller.name, "label": controller.name, "block": label, "index": index,
            "protocol_seed": cfg.seed, "scenario": scenario.name if scenario is not None else None}
    rec, recording = record_episode(world, controller, seed, meta, **kwargs)
    if steps:
        bad = [t for t in steps if not 0 <= t < rec.steps]
        if bad:
            raise InputError(f"steps: {bad} outside the episode's {rec.steps} steps")
        chosen = sorted(set(steps))
    else:
        chosen = choose_steps(rec, n_steps)
    why = step_reasons(rec)
    return Explanation(rec, chosen, recording, {t: why[t] for t in chosen})


def format_step(item: dict[str, Any]) -> str:
    """A readable account of one decision."""
    tr = item["trace"]
    why = f" [{', '.join(item['why'])}]" if item.get("why") else ""
    lines = [f"step {item['step']}{why}: {item['outcome']} (min surface distance {item['min_surface_distance']:.2f} m), "
             f"{len(item['events'])} event(s)"]
    for e in item["events"]:
        lines.append(f"    {e['type']:<7} at {np.round(e['rel_pos'], 2).tolist()} m, rel. velocity "
                     f"{np.round(e['rel_vel'], 2).tolist()} m/s")
    believed = tr.get("world_model")
    if believed:
        lines.append(f"    world model: {len(believed)} bod{'y' if len(believed) == 1 else 'ies'} believed")
        for w in believed:
            terms = {"sway": lambda w: f" {w['sway_hz']:.2f} Hz, {w['sway_amplitude']:.2f} m",
                     "turn": lambda w: f" {w['turn_rate_deg']:+.1f} deg/s, {w['accel']:+.2f} m/s²",
                     "pursuit": lambda w: f" at most {w['pursuit_rate_deg']:.1f} deg/s toward the ego, "
                                          f"{w['speed']:.2f} m/s"}.get(w["model"])
            track = "untracked" if w["track"] is None or w["track"] < 0 else f"track {w['track']}"
            lines.append(f"      {w['type']:<7} {track}{' (coasting)' if w['coasting'] else ''} at "
                         f"{np.round(w['rel_pos'], 2).tolist()} m: {w['model']}{terms(w) if terms else ''}, "
                         f"uncertainty {w['radius']:.2f} m + {w['growth']:.2f} m/s")
    if tr.get("failsafe"):
        lines.append(f"    FAILSAFE ({tr['failsafe']}): {tr.get('safe_action')} - {tr.get('reason', '')}")
    if not tr.get("engaged"):
        if not tr.get("failsafe"):
            lines.append("    no event: nominal velocity, no retrieval")
    else:
        lines.append(f"    latent energy ‖z‖² = {tr['latent_energy']:.4f}; chosen cluster {tr['chosen_cluster']}"
                     + ("; FORCED to the nearest entry (every candidate raised the energy)"
                        if tr["forced_nearest"] else ""))
        lines.append("    rank  entry    source  ep   step       d²       weight  w used  ΔV        "
                     "accepted cluster action (m/s)")
        for r, c in enumerate(tr["candidates"]):
            used = f"{c['used_weight']:<6.3f}" if c.get("used") else "-     "
            steps = f"{c['step']}-{c['step'] + c['span'] - 1}" if c.get("span", 1) > 1 else str(c["step"])
            lines.append(f"    {r:<4}  {c['index']:<7}  {c['source']:<6}  {c['episode']:<3}  {steps:<9}  "
                         f"{c['distance']:<7.4f}  {c['weight']:<6.3f}  {used}  {c['delta_v']:<+9.5f} "
                         f"{str(c['accepted']):<8} {c['cluster']:<7} {np.round(c['action'], 2).tolist()}")
        lines.append("    (weight: the retrieval softmax; w used: after the filter, renormalised over the used "
                     "candidates, summing to 1)")
        check = tr.get("verification")
        if isinstance(check, dict):
            what = "the wide search" if check["flown"] == "search" else (
                f"{check['flown']} {check['flown_slot']}" if check["flown"] in ("entry", "cluster") else check["flown"])
            lines.append(f"    forecast check: {what} flew ({check['candidates_scored']} candidates scored"
                         + ("; the fused action was predicted to make contact" if check["unsafe_proposal"] else "")
                         + ")")
            for r, c in enumerate(tr["candidates"]):
                if c.get("passed_over"):
                    lines.append(f"    entry {c['index']} (rank {r}) passed over: {c['passed_over']}")
    if "residual" in tr:
        lines.append(f"    residual {np.round(tr['residual'], 2).tolist()} + nominal {np.round(tr['nominal'], 2).tolist()}"
                     f" -> command {np.round(tr['command'], 2).tolist()} m/s")
    return "\n".join(lines)


_COLOURS = {"drone": "tab:red", "bird": "tab:orange", "static": "tab:gray"}


def plot_explanation(ex: Explanation, path: str | os.PathLike, world: WorldConfig | None = None) -> Path:
    """Two views per chosen step, in the ego's frame: from above (x, y) and from the side (x, z)."""
    plt = pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    w = world or WorldConfig()
    radius = {"drone": w.intruder_radius[0], "bird": w.intruder_radius[1], "static": w.intruder_radius[2]}
    n = max(1, len(ex.steps))
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n + 0.6, 8.4), squeeze=False, layout="constrained")
    colours = plt.get_cmap("tab10")
    lim = 6.0
    for col, t in enumerate(ex.steps or [None]):
        for row, (i, j, name) in enumerate(((0, 1, "y"), (0, 2, "z"))):
            ax = axes[row][col]
            ax.set_aspect("equal")
            ax.set_xlim(-lim, lim)
            ax.set_ylim(-lim, lim)
            ax.set_xlabel("x − x_ego (m); arrows 1 m per m/s")
            ax.set_ylabel(f"{name} − {name}_ego (m)")
            ax.grid(alpha=0.25)
            if t is None:
                ax.set_title("no engaged step")
                continue
            item = ex.step(t)
            tr = item["trace"]
            ax.add_patch(Circle((0, 0), w.ego_radius, color="black", zorder=5))
            if row == 1 and w.ground:
                z_ego = float(ex.record.positions[t][2])
                ax.axhline(-z_ego, color="saddlebrown", lw=2)
            for e in item["events"]:
                if e["type"] not in radius:
                    continue
                p, v = np.array(e["rel_pos"]), np.array(e["rel_vel"])
                ax.add_patch(Circle((p[i], p[j]), radius[e["type"]], color=_COLOURS[e["type"]], zorder=4))
                ax.plot([p[i], p[i] + 0.5 * v[i]], [p[j], p[j] + 0.5 * v[j]], color=_COLOURS[e["type"]], lw=1, alpha=0.7)
            for c in tr.get("candidates", []):
                a = np.array(c["action"])
                style = dict(color=colours(c["cluster"] % 10) if c["accepted"] else "lightgray",
                             ls="-" if c["accepted"] else "--", lw=1 + 5 * c.get("used_weight", 0.0), alpha=0.9)
                ax.plot([0, a[i]], [0, a[j]], **style)
            if "nominal" in tr:
                nom, cmd = np.array(tr["nominal"]), np.array(tr["command"])
                ax.annotate("", xy=(nom[i], nom[j]), xytext=(0, 0),
                            arrowprops=dict(arrowstyle="->", color="tab:green", lw=2))
                ax.annotate("", xy=(cmd[i], cmd[j]), xytext=(0, 0), arrowprops=dict(arrowstyle="->", color="black", lw=2))
            view = "from above" if row == 0 else "from the side"
            extra = [w for w in item["why"] if w != item["outcome"]]
            ax.set_title(f"step {t}: {item['outcome']}" + (f" ({', '.join(extra)})" if extra else "")
                         + f"\n{view}", fontsize=10)
    handles = [
        Line2D([], [], marker="o", ls="", color="black", label="ego"),
        *(Line2D([], [], marker="o", ls="", color=c, label=f"{k} (true radius; line: 0.5 s of rel. velocity)"
                 if k == "drone" else k) for k, c in _COLOURS.items()),
        Line2D([], [], color="saddlebrown", lw=2, label="ground (z = 0)"),
        Line2D([], [], color=colours(0), lw=3, label="accepted candidate action (colour: cluster; width: weight used)"),
        Line2D([], [], color="lightgray", ls="--", label="rejected by the filter"),
        Line2D([], [], color="tab:green", lw=2, label="nominal velocity"),
        Line2D([], [], color="black", lw=2, label="executed command"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(4, len(handles)), fontsize=8, frameon=False)
    fig.suptitle("ERA decisions in the ego frame: retrieved maneuvers, the filter, the command", fontsize=11)
    return save_figure(fig, path, dpi=110)


def write_explanation(ex: Explanation, out_dir: str | os.PathLike, meta: dict[str, Any]) -> str:
    """``explain.json``, ``explain.png``, ``recording.npz`` and ``replay.html``; returns the printed text."""
    out = Path(out_dir)
    items = [ex.step(t) for t in ex.steps]
    write_json(out / "explain.json", {"format": "era-explain", "version": 1, "meta": meta,
                                      "episode": {"reached": ex.record.reached, "steps": ex.record.steps},
                                      "recording": RECORDING_FILE if ex.recording is not None else None,
                                      "steps": items})
    if ex.recording is not None:
        rec = Recording(ex.recording.arrays, {**ex.recording.meta, **{k: v for k, v in meta.items() if k == "checkpoint"}})
        rec.save(out / RECORDING_FILE)
        write_page([rec], out / "replay.html", title=f"era explain: {rec.name}, {rec.meta.get('block')} "
                                                     f"episode {rec.meta.get('index')}")
    plot_explanation(ex, out / "explain.png")
    return "\n\n".join(format_step(i) for i in items)
