"""The paper's limitations as a table (``era robustness``): every method on a curriculum block, the
dilemma blocks and the blocks whose intruders manoeuvre, pursue or gust (where a constant-velocity
forecast is wrong), under every perception / dynamics condition, with intervals, how much each
method loses from the reference condition (the first, ``clean/point``), and paired verdicts
against the planner in it.

Writes into ``--out``: ``robustness.json`` (rows: one per method, block and condition, the
benchmark's rows with ``condition``, ``perception`` and ``dynamics`` added; ``pooled``: per method
and condition, crash-free and goal-reaching flights over every block's episodes with 95 %
bootstrap intervals, and their change from the reference; ``cws``: the fork diagnosis of an ERA
checkpoint; ``paired``: every method against ``RobustnessConfig.reference``, per block and metric),
``robustness.csv``, ``robustness.md`` and ``robustness.png`` (crash-free flights per
method and condition, pooled over the blocks, with intervals).

The CWS diagnosis (:func:`cws_diagnosis`) flies ERA (with CWS) on the fork blocks and counts, per
engaged decision, whether its accepted candidates split into clusters, whether two of them point in
opposite directions (cosine < 0), and how far the CWS action lies from the plain weighted mean that
``era-nocws`` would fly at the same state.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from era.artifacts.io import read_json, write_json, write_text
from era.artifacts.plots import pyplot, save_figure
from era.artifacts.tables import markdown_table
from era.config import to_dict
from era.controllers.registry import make_controller
from era.errors import InputError
from era.eval.config import BenchConfig, RobustnessConfig
from era.eval.protocol import MethodSpec, make_episode, run_methods
from era.eval.report import rows_to_csv
from era.eval.stats import bootstrap_seed, rate_interval
from era.retrieval.selection import fuse
from era.world.config import WorldConfig
from era.world.rollout import run_episode
from era.world.spawners.forks import FORK_BLOCKS

FORMAT = "era-robustness"
VERSION = 1
#: Opposite candidates: accepted actions whose cosine similarity is below this.
OPPOSITE_COSINE = 0.0


def condition_config(cfg: RobustnessConfig, condition: str) -> BenchConfig:
    """The benchmark protocol of one ``PERCEPTION/DYNAMICS`` condition."""
    perception, _, dynamics = condition.partition("/")
    return BenchConfig(blocks=cfg.blocks, episodes=cfg.episodes, max_steps=cfg.max_steps, seed=cfg.seed,
                       workers=cfg.workers, bootstrap_resamples=cfg.bootstrap_resamples, perception=perception,
                       world=WorldConfig(dynamics=dynamics))


def _interval(flags: list[bool], cfg: RobustnessConfig, *names: str) -> list[float] | None:
    if cfg.bootstrap_resamples == 0:
        return None
    num = np.asarray(flags, float)
    ci = rate_interval(num, np.ones_like(num), seed=bootstrap_seed(cfg.seed, *names), resamples=cfg.bootstrap_resamples)
    return None if ci is None else [float(ci[0]), float(ci[1])]


def pooled_rows(episodes: list[dict[str, Any]], cfg: RobustnessConfig) -> list[dict[str, Any]]:
    """Per method and condition, over every block's episodes: crash-free and goal-reaching flights
    (with intervals) and their change from the reference condition (``cfg.conditions[0]``)."""
    out = []
    methods = list(dict.fromkeys(e["method"] for e in episodes))
    for m in methods:
        ref: dict[str, float] = {}
        for c in cfg.conditions:
            eps = [e for e in episodes if e["method"] == m and e["condition"] == c]
            if not eps:
                continue
            crash_free = [e["collision_steps"] == 0 for e in eps]
            reached = [bool(e["reached"]) for e in eps]
            row = {"method": m, "condition": c, "n_episodes": len(eps),
                   "crash_free_rate": float(np.mean(crash_free)),
                   "crash_free_rate_ci95": _interval(crash_free, cfg, m, c, "crash_free"),
                   "goal_reach_rate": float(np.mean(reached)),
                   "goal_reach_rate_ci95": _interval(reached, cfg, m, c, "goal_reach"),
                   "collision_steps": int(sum(e["collision_steps"] for e in eps))}
            if c == cfg.conditions[0]:
                ref = {k: row[k] for k in ("crash_free_rate", "goal_reach_rate")}
            row["crash_free_change"] = row["crash_free_rate"] - ref["crash_free_rate"] if ref else None
            row["goal_reach_change"] = row["goal_reach_rate"] - ref["goal_reach_rate"] if ref else None
            out.append(row)
    return out


def cws_diagnosis(checkpoint: str, bench: BenchConfig, blocks: tuple[str, ...] = FORK_BLOCKS) -> dict[str, Any]:
    """Fly ERA (with CWS) on ``blocks`` and count how often CWS could matter (see the module docstring).

    Returns, per block and in total: engaged decisions (a retrieval), those with 2+ accepted candidates,
    with 2+ clusters among them, with an opposite pair (cosine < 0), the mean and 90th percentile of
    ``‖a_CWS − a_mean‖`` (m/s) over retrievals, and the fraction of retrievals where it exceeds 0.5 m/s.
    """
    result: dict[str, Any] = {}
    total: dict[str, list] = {"diff": [], "n_acc": [], "n_clu": [], "opp": []}
    for block in blocks:
        acc_d: dict[str, list] = {"diff": [], "n_acc": [], "n_clu": [], "opp": []}
        for i in range(bench.episodes):
            ctrl = make_controller("era", checkpoint=checkpoint)
            actions_bank = ctrl.checkpoint.bank.action

            def seen(t, obs, cmd, out, ctrl=ctrl, bank=actions_bank, d=acc_d):
                dec = ctrl.last_decision
                if dec is None or len(dec.rows) == 0:
                    return
                idx = np.maximum(dec.indices, 0)
                acts = np.asarray(bank[idx], np.float64)
                acc = dec.accepted & (dec.indices >= 0)
                acc_f = acc.copy()
                acc_f[:, 0] |= ~acc.any(axis=1)  # a filter fallback flies the nearest alone
                w = np.where(dec.indices >= 0, dec.weights, 0.0)
                a_cws = fuse(acts, w, acc_f, True)[0]
                a_mean = fuse(acts, w, acc_f, False)[0]
                unit = acts / np.maximum(np.linalg.norm(acts, axis=-1, keepdims=True), 1e-9)
                cos = np.einsum("nid,njd->nij", unit, unit)
                both = acc_f[:, :, None] & acc_f[:, None, :]
                d["diff"] += np.linalg.norm(a_cws - a_mean, axis=1).tolist()
                d["n_acc"] += acc_f.sum(axis=1).tolist()
                clusters = np.where(acc_f, dec.cluster, -1)
                d["n_clu"] += [len(set(r[r >= 0].tolist())) or 1 for r in clusters]
                d["opp"] += (np.where(both, cos, 1.0).min(axis=(1, 2)) < OPPOSITE_COSINE).tolist()

            world, seed, kwargs = make_episode(bench, block, i)
            run_episode(world, ctrl, seed, on_step=seen, **kwargs)
        result[block] = _summary(acc_d)
        for k in total:
            total[k] += acc_d[k]
    result["all"] = _summary(total)
    result["episodes_per_block"] = bench.episodes
    return result


def _summary(d: dict[str, list]) -> dict[str, Any]:
    n = len(d["diff"])
    diff = np.asarray(d["diff"])
    return {"retrievals": n,
            "multi_accepted": int(np.sum(np.asarray(d["n_acc"]) >= 2)),
            "multi_cluster": int(np.sum(np.asarray(d["n_clu"]) >= 2)),
            "opposite_pair": int(np.sum(d["opp"])),
            "cws_vs_mean_mean": float(diff.mean()) if n else None,
            "cws_vs_mean_p90": float(np.quantile(diff, 0.9)) if n else None,
            "cws_vs_mean_over_0.5": float(np.mean(diff > 0.5)) if n else None}


def run_robustness(specs: list[MethodSpec], cfg: RobustnessConfig | None = None, progress: bool = True,
                   checkpoint: str | None = None) -> dict[str, Any]:
    """Every method on every block under every condition; with ``checkpoint``, also the CWS diagnosis."""
    cfg = cfg or RobustnessConfig()
    if not specs:
        raise InputError("methods: expected at least one method")
    rows, episodes = [], []
    for c in cfg.conditions:
        bench = condition_config(cfg, c)
        res = run_methods(specs, bench, progress=progress)
        perception, _, dynamics = c.partition("/")
        rows += [{"condition": c, "perception": perception, "dynamics": dynamics, **r} for r in res.rows]
        episodes += [{"condition": c, **e} for e in res.episodes]
    out: dict[str, Any] = {"format": FORMAT, "version": VERSION, "config": to_dict(cfg),
                           "methods": [s.label for s in specs], "rows": rows, "pooled": pooled_rows(episodes, cfg),
                           "episodes": episodes, "cws": None}
    out["paired"] = paired_rows(episodes, cfg, [s.label for s in specs])
    forks = tuple(b for b in cfg.blocks if b in FORK_BLOCKS)
    if checkpoint and forks:
        out["cws"] = cws_diagnosis(checkpoint, condition_config(cfg, cfg.conditions[0]), forks)
    return out


#: What the paired verdicts compare: (metric, claim): a method's success is higher, its collision steps
#: per flight lower, than the reference's.
PAIRED_METRICS = (("success_rate", ">"), ("collision_steps_per_flight", "<"))


def paired_rows(episodes: list[dict[str, Any]], cfg: RobustnessConfig, methods: list[str]) -> list[dict[str, Any]]:
    """Every method against ``cfg.reference`` on the same episodes of each block, in the first
    condition: the difference, its 95 % interval and the verdict, per metric of :data:`PAIRED_METRICS`."""
    if cfg.reference is None or cfg.reference not in methods:
        return []
    from era.eval.metrics import compare_methods

    first = cfg.conditions[0]
    eps = [e for e in episodes if e["condition"] == first]
    bench = condition_config(cfg, first)
    rows = []
    for b in cfg.blocks:
        for m in methods:
            if m == cfg.reference:
                continue
            for metric, claim in PAIRED_METRICS:
                c = compare_methods(eps, b, m, cfg.reference, metric, claim, bench)
                rows.append({"block": b, "method": m, "reference": cfg.reference, "metric": metric, "claim": claim,
                             "value": c.a, "reference_value": c.b, "difference": c.difference,
                             "ci95": None if c.ci95 is None else [float(c.ci95[0]), float(c.ci95[1])],
                             "verdict": c.verdict})
    return rows


def _ci(ci: list[float] | None) -> str:
    return "" if ci is None else f" [{ci[0]:.2f}, {ci[1]:.2f}]"


def format_markdown(data: dict[str, Any]) -> str:
    """``robustness.md``: the pooled table, the per-block crash-free table and the CWS diagnosis."""
    cfg = data["config"]
    conds = cfg["conditions"]
    change = lambda x: "" if x is None else f"{x:+.2f}"  # noqa: E731
    pooled = [[r["method"], r["condition"], f"{r['crash_free_rate']:.2f}{_ci(r['crash_free_rate_ci95'])}",
               change(r["crash_free_change"]), f"{r['goal_reach_rate']:.2f}{_ci(r['goal_reach_rate_ci95'])}",
               change(r["goal_reach_change"])] for r in data["pooled"]]
    lines = [f"# Robustness: {', '.join(cfg['blocks'])}, {cfg['episodes']} episodes per block and condition", "",
             "Crash-free flights (no collision step) and goal-reaching flights, pooled over the blocks, with 95 % "
             f"bootstrap intervals; change from {conds[0]} in parentheses.", "",
             *markdown_table(["method", "condition", "crash-free", "(change)", "goal reached", "(change)"], pooled,
                             compact_rule=True)]
    per_block = []
    for m in data["methods"]:
        for b in cfg["blocks"]:
            cells = []
            for c in conds:
                r = next((x for x in data["rows"] if x["method"] == m and x["block"] == b and x["condition"] == c), None)
                if r is None:
                    cells.append("-")
                else:
                    col = "-" if r["collision_rate"] is None else f"{r['collision_rate']:.3f}"
                    cells.append(f"{r['crash_free_rate']:.2f}{_ci(r.get('crash_free_rate_ci95'))} / {col}")
            per_block.append([m, b, *cells])
    lines += ["", "Per block: crash-free rate [95 % CI] / collision rate (per engaged step).", "",
              *markdown_table(["method", "block", *conds], per_block, compact_rule=True)]
    paired = data.get("paired") or []
    if paired:
        ref = paired[0]["reference"]
        num = lambda x, sign="": "-" if x is None else f"{x:{sign}.3f}"  # noqa: E731
        body = [[r["block"], r["method"], r["metric"].replace("_", " "), num(r["value"]), num(r["reference_value"]),
                 num(r["difference"], "+") + ("" if r["ci95"] is None else
                                              f" [{r['ci95'][0]:+.3f}, {r['ci95'][1]:+.3f}]"), r["verdict"]]
                for r in paired]
        lines += ["", f"## Against {ref}, episode by episode ({conds[0]})", "",
                  "Paired bootstrap of the per-episode difference (method − reference), 95 %: success higher, "
                  "collision steps per flight lower.", "",
                  *markdown_table(["block", "method", "metric", "method", ref, "difference", "verdict"], body,
                                  compact_rule=True)]
    cws = data.get("cws")
    if cws:
        body = [[b, s["retrievals"], s["multi_accepted"], s["multi_cluster"], s["opposite_pair"],
                 f"{s['cws_vs_mean_mean']:.3f}", f"{s['cws_vs_mean_p90']:.3f}", f"{s['cws_vs_mean_over_0.5']:.3f}"]
                for b, s in cws.items() if isinstance(s, dict) and s["retrievals"]]
        lines += ["", f"## CWS on the fork blocks ({cws['episodes_per_block']} episodes per block, ERA with CWS)", "",
                  *markdown_table(["block", "retrievals", "2+ accepted", "2+ clusters", "opposite pair",
                                   "mean ‖a_CWS − a_mean‖ (m/s)", "p90", "> 0.5 m/s"], body, compact_rule=True)]
    return "\n".join(lines) + "\n"


def plot_crash_free(data: dict[str, Any], path: str | os.PathLike) -> Path:
    """The headline bar chart: crash-free flights per method and condition, pooled over the blocks."""
    plt = pyplot()
    conds = data["config"]["conditions"]
    methods = data["methods"]
    fig, ax = plt.subplots(figsize=(max(6.0, 2.0 + 0.3 * len(methods) * len(conds)) + 2.2, 4.4))
    width = 0.8 / len(conds)
    x = np.arange(len(methods))
    for j, c in enumerate(conds):
        vals, lo, hi = [], [], []
        for m in methods:
            r = next((p for p in data["pooled"] if p["method"] == m and p["condition"] == c), None)
            v = r["crash_free_rate"] if r else np.nan
            ci = r["crash_free_rate_ci95"] if r and r["crash_free_rate_ci95"] else [v, v]
            vals.append(v)
            lo.append(max(v - ci[0], 0.0))
            hi.append(max(ci[1] - v, 0.0))
        ax.bar(x + (j - (len(conds) - 1) / 2) * width, vals, width, yerr=[lo, hi], capsize=2, label=c)
    ax.set_xticks(x, methods)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("method")
    ax.set_ylabel("crash-free flights (fraction of episodes)")
    ax.set_title(f"Crash-free flights per method and condition\n{', '.join(data['config']['blocks'])}, "
                 f"{data['config']['episodes']} episodes per block, 95 % bootstrap CI")
    ax.legend(title="perception / dynamics", fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)


def write_robustness(data: dict[str, Any], out_dir: str | os.PathLike) -> Path:
    """Write robustness.json / .csv / .md / .png under ``out_dir``; returns the JSON path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plot_crash_free(data, out / "robustness.png")
    write_text(out / "robustness.csv", rows_to_csv(data["rows"]))
    write_text(out / "robustness.md", format_markdown(data))
    # NumPy scalars as plain numbers; written with its hash, so a truncated or edited file is refused
    return write_json(out / "robustness.json", json.loads(json.dumps(data, default=float)))


def read_robustness(path: str | os.PathLike) -> dict[str, Any]:
    """A ``robustness.json`` written by :func:`write_robustness` (another format, version or a
    corrupt file is refused)."""
    return read_json(path, FORMAT, VERSION, "robustness report")


def default_methods(checkpoint: str | None, models: dict[str, str] | None = None) -> list[MethodSpec]:
    """Every method available: ERA as deployed (its check on the world model), ERA on the raw list's forecast
    (``era:cv``), the paper's ERA and ERA without CWS (with a checkpoint), the planner as deployed and on the raw
    list (``planner:cv``), MPPI (on the world model), VPF, BC / PPO (with their models), MPC and the oracle."""
    specs = []
    if checkpoint:
        specs += [MethodSpec("era", "era", {"checkpoint": checkpoint}),
                  MethodSpec("era:cv", "era", {"checkpoint": checkpoint, "forecast": "cv"})]
        specs += [MethodSpec(m, m, {"checkpoint": checkpoint}) for m in ("era-paper", "era-nocws")]
    specs += [MethodSpec("planner", "planner"), MethodSpec("planner:cv", "planner", {"forecast": "cv"}),
              MethodSpec("mppi", "mppi"), MethodSpec("vpf", "vpf")]
    for m, path in (models or {}).items():
        specs.append(MethodSpec(m, m, {"model": path}))
    specs += [MethodSpec("mpc", "mpc"), MethodSpec("oracle", "oracle")]
    return specs


__all__ = ["FORMAT", "condition_config", "cws_diagnosis", "default_methods", "format_markdown", "plot_crash_free",
           "paired_rows", "pooled_rows", "read_robustness", "run_robustness", "write_robustness"]
