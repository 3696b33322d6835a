"""Benchmark output: the printed table, ``results.json``, ``results.csv`` and ``results.png``."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from era.artifacts.io import file_sha256, read_json, write_json, write_text
from era.artifacts.plots import pyplot, save_figure
from era.artifacts.tables import text_table
from era.eval.metrics import ROW_COLUMNS
from era.eval.protocol import BenchResult

RESULTS_FORMAT, RESULTS_VERSION = "era-bench-results", 4
# 2: self-hashed, with the renderings' hashes. 3: rows and episodes name the block ``block`` (was
# ``difficulty``), a checkpoint's refinement episode is ``refinement_episodes`` (was ``episodes``),
# rows carry the rates' ``_ci95`` intervals and the per-flight figures. 4: the stability filter's
# forced-nearest share is ``forced_nearest_rate`` (was ``fallback_rate``). Versions 2 and 3 are still read.
READABLE_VERSIONS = (2, 3, 4)

#: The printed table, per block: (caption, columns); a column is (row key, header), and a rate
#: with an interval is printed as ``value [lo, hi]``.
TABLE_SECTIONS = (
    ("Per engaged step, pooled over the block's N episodes",
     (("method", "Method"), ("refinement_episodes", "RefEpisodes"), ("n_episodes", "N"),
      ("success_rate", "Success"), ("collision_rate", "Collision"), ("warning_rate", "Warning"))),
    ("Per flight (share of the N episodes); clearance: min surface distance of each episode",
     (("method", "Method"), ("n_episodes", "N"), ("goal_reach_rate", "GoalReach"), ("crash_free_rate", "CrashFree"),
      ("deadlock_rate", "Deadlock"), ("collision_steps_per_flight", "CollSteps"),
      ("min_clearance_median", "MinClear median (m)"),
      ("min_clearance_p5", "MinClear p5 (m)"))),
    ("Cost",
     (("method", "Method"), ("avg_steps", "AvgSteps"), ("avg_final_distance", "FinalDist (m)"),
      ("reaction_time_ms", "React (ms)"), ("bank_size", "Bank"), ("filter_rejection_rate", "Rejected"),
      ("coverage_fallback_rate", "CovFallback"), ("mean_confidence", "MeanConf"), ("failsafe_rate", "Failsafe"))),
)

#: The table's last line.
LEGEND = ("Success = share of engaged steps with neither warning nor collision; [lo, hi] = 95 % bootstrap "
          "interval (BCa, whole episodes resampled), [-] = none (under 2 episodes, nothing engaged, or every "
          "episode alike); Deadlock = goal not reached, step limit hit within deadlock_radius (5 m by default) of the goal; "
          "CollSteps = mean collision steps per flight (exposure: a flight that reaches the goal sooner has fewer); "
          "CovFallback = share of ERA's engaged decisions its coverage fallback flew (VPF or brake), MeanConf = their "
          "mean confidence.")


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4f}" if abs(value) < 10 else f"{value:.1f}"
    return str(value)


def _cell(row: dict[str, Any], key: str) -> str:
    value = row.get(key)
    if f"{key}_ci95" not in row:
        return _fmt(value)
    ci = row[f"{key}_ci95"]
    return f"{_fmt(value)} " + ("[-]" if ci is None else f"[{ci[0]:.4f}, {ci[1]:.4f}]")


def format_table(rows: list[dict[str, Any]]) -> str:
    """Rows as fixed-width text tables, three per block (per engaged step, per flight, cost),
    ending with a one-line legend."""
    out = []
    for block in dict.fromkeys(r["block"] for r in rows):
        block_rows = [r for r in rows if r["block"] == block]
        out.append(f"== {block} ==")
        for caption, columns in TABLE_SECTIONS:
            out.append(caption)
            out += text_table([h for _, h in columns], [[_cell(r, k) for k, _ in columns] for r in block_rows], rule=True)
            out.append("")
    out.append(LEGEND)
    return "\n".join(out) + "\n"


def rows_to_csv(rows: list[dict[str, Any]]) -> str:
    """CSV text with the §6 columns; lists (per-episode clearances, ``[lo, hi]`` intervals) are
    joined with ';', None is empty."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(ROW_COLUMNS), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ";".join(_fmt(v) for v in r[k]) if isinstance(r.get(k), list) else ("" if r.get(k) is None else r[k])
                    for k in ROW_COLUMNS})
    return buf.getvalue()


#: The figure's two panel rows: (key, legend label, colour) of each rate.
STEP_RATES = (("success_rate", "success (safe step)", "#4c9a2a"), ("warning_rate", "warning", "#f2b134"),
              ("collision_rate", "collision", "#c0392b"))
FLIGHT_RATES = (("goal_reach_rate", "goal reached", "#2e86c1"), ("crash_free_rate", "crash-free", "#7d3c98"),
                ("deadlock_rate", "deadlock", "#7f8c8d"))


def _rate_bars(ax: Any, rows: list[dict[str, Any]], rates: tuple[tuple[str, str, str], ...]) -> None:
    """Grouped bars of ``rates`` per method, with the 95 % intervals as error bars."""
    x, width = np.arange(len(rows)), 0.8 / len(rates)
    for j, (key, label, color) in enumerate(rates):
        vals = np.array([np.nan if r.get(key) is None else r[key] for r in rows], dtype=float)
        at = x + (j - (len(rates) - 1) / 2) * width
        ax.bar(at, vals, width, color=color, label=label)
        with_ci = [i for i, r in enumerate(rows) if r.get(f"{key}_ci95") is not None and r.get(key) is not None]
        if with_ci:  # a rate without an interval gets no error bar (not a zero-width one)
            lo, hi = (np.array([rows[i][f"{key}_ci95"][k] for i in with_ci]) for k in (0, 1))
            err = np.maximum(0.0, [vals[with_ci] - lo, hi - vals[with_ci]])
            ax.errorbar(at[with_ci], vals[with_ci], yerr=err, fmt="none", ecolor="black", elinewidth=1.0, capsize=2.5)
    ax.set_xticks(x, [r["method"] for r in rows], rotation=30 if len(rows) > 4 else 0, ha="right" if len(rows) > 4 else "center",
                  fontsize=8)
    ax.set_ylim(0, 1.25)  # room for the legend above 1
    ax.set_yticks([0, 0.2, 0.4, 0.6, 0.8, 1.0])
    ax.set_xlabel("method")


def plot_rates(rows: list[dict[str, Any]], path: str | os.PathLike) -> Path:
    """Per block: the per-step rates (top) and the per-flight rates (bottom) of every method,
    each with its 95 % bootstrap interval as an error bar."""
    plt = pyplot()
    blocks = list(dict.fromkeys(r["block"] for r in rows))
    n_methods = max(sum(r["block"] == b for r in rows) for b in blocks)
    fig, axes = plt.subplots(2, len(blocks), figsize=((3.6 + 0.9 * n_methods) * len(blocks), 7.2), squeeze=False)
    for col, block in enumerate(blocks):
        br = [r for r in rows if r["block"] == block]
        n = sorted({r.get("n_episodes") for r in br}, key=str)
        top, bottom = axes[0][col], axes[1][col]
        _rate_bars(top, br, STEP_RATES)
        top.set_title(f"{block}, N = {'/'.join(map(str, n))} episodes: per engaged step", fontsize=9)
        top.set_ylabel("share of engaged steps (0–1)")
        _rate_bars(bottom, br, FLIGHT_RATES)
        bottom.set_title(f"{block}: per flight", fontsize=9)
        bottom.set_ylabel("share of episodes (0–1)")
    for ax in axes[:, 0]:
        ax.legend(loc="upper left", fontsize=7, ncol=3, framealpha=0.9)
    fig.suptitle("Benchmark rates with 95 % bootstrap intervals over episodes (BCa)\nno error bar: no interval "
                 "(under 2 episodes, nothing engaged, or every episode alike)", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)


def write_results(result: BenchResult, out_dir: str | os.PathLike, meta: dict[str, Any] | None = None) -> Path:
    """Write ``results.json`` (``{"rows": [...], "episodes": [...]}``), ``results.csv`` and ``results.png``;
    its ``meta`` records the machine's dispatch (:func:`era.machine.dispatch`) beside ``meta``."""
    from era import machine

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "results.csv", rows_to_csv(result.rows))
    plot_rates(result.rows, out / "results.png")
    # the JSON is written last: it carries the hashes of the renderings beside it, and its own
    write_json(out / "results.json", {"format": RESULTS_FORMAT, "version": RESULTS_VERSION,
                                      "meta": {**(meta or {}), "machine": machine.dispatch()},
                                      "files": {n: file_sha256(out / n) for n in ("results.csv", "results.png")},
                                      "rows": result.rows, "episodes": result.episodes})
    return out


def _file_version(path: str | os.PathLike) -> Any:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None  # read_json says what is wrong with it
    return data.get("version") if isinstance(data, dict) else None


def upgrade_v2(data: dict[str, Any]) -> dict[str, Any]:
    """A version-2 ``results.json`` in the version-3 shape: ``difficulty`` becomes ``block``, a row's
    ``episodes`` (the checkpoint's) becomes ``refinement_episodes``, and the columns version 2 did not
    have (intervals, per-flight figures) are None."""
    rows = []
    for r in data["rows"]:
        r = dict(r)
        r["block"], r["refinement_episodes"] = r.pop("difficulty"), r.pop("episodes")
        rows.append({k: r.get(k) for k in ROW_COLUMNS} | r)
    episodes = [{("block" if k == "difficulty" else k): v for k, v in e.items()} for e in data["episodes"]]
    return {**data, "version": RESULTS_VERSION, "upgraded_from": 2, "rows": rows, "episodes": episodes}


def read_results(path: str | os.PathLike) -> dict[str, Any]:
    """A ``results.json`` (verified: format, version, content hash), in the current shape: a
    version-2 file is read and upgraded (:func:`upgrade_v2`)."""
    version = _file_version(path)
    data = read_json(path, RESULTS_FORMAT, version if version in READABLE_VERSIONS else RESULTS_VERSION,
                     "benchmark results")
    return upgrade(data)


def upgrade(data: dict[str, Any]) -> dict[str, Any]:
    """An older ``results.json`` in the current shape: version 2's keys (:func:`upgrade_v2`), and
    before version 4 the forced-nearest share's name, ``fallback_rate``."""
    old = data["version"]
    if old == 2:
        data = upgrade_v2(data)
    if old < 4:
        rows = [{("forced_nearest_rate" if k == "fallback_rate" else k): v for k, v in r.items()} for r in data["rows"]]
        data = {**data, "version": RESULTS_VERSION, "upgraded_from": old, "rows": rows}
    return data
