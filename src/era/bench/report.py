"""Benchmark output: the printed table, ``results.json``, ``results.csv`` and ``results.png``."""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any

from ..io import file_sha256, read_json, save_figure, write_json, write_text
from .metrics import ROW_COLUMNS
from .protocol import BenchResult

RESULTS_FORMAT, RESULTS_VERSION = "era-bench-results", 2  # 2: self-hashed, with the renderings' hashes

#: The paper's Table II columns, as printed.
TABLE_COLUMNS = (
    ("method", "Method"), ("episodes", "Episodes"), ("success_rate", "Success"),
    ("collision_rate", "Collision"), ("warning_rate", "Warning"), ("goal_reach_rate", "GoalReach"),
    ("avg_steps", "AvgSteps"), ("avg_final_distance", "FinalDist"), ("reaction_time_ms", "React(ms)"),
    ("bank_size", "Bank"), ("filter_rejection_rate", "Rejected"),
)


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4f}" if abs(value) < 10 else f"{value:.1f}"
    return str(value)


def format_table(rows: list[dict[str, Any]]) -> str:
    """Rows as a fixed-width text table, one block per difficulty."""
    out = []
    for block in dict.fromkeys(r["difficulty"] for r in rows):
        block_rows = [r for r in rows if r["difficulty"] == block]
        cells = [[h for _, h in TABLE_COLUMNS]] + [[_fmt(r[k]) for k, _ in TABLE_COLUMNS] for r in block_rows]
        widths = [max(len(c[i]) for c in cells) for i in range(len(TABLE_COLUMNS))]
        out.append(f"== {block} ==")
        for j, c in enumerate(cells):
            out.append("  ".join(x.ljust(w) if i == 0 else x.rjust(w) for i, (x, w) in enumerate(zip(c, widths))))
            if j == 0:
                out.append("  ".join("-" * w for w in widths))
        out.append("")
    return "\n".join(out)


def rows_to_csv(rows: list[dict[str, Any]]) -> str:
    """CSV text with the §6 columns; per-episode lists are joined with ';'."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(ROW_COLUMNS), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ";".join(_fmt(v) for v in r[k]) if isinstance(r[k], list) else ("" if r[k] is None else r[k])
                    for k in ROW_COLUMNS})
    return buf.getvalue()


def plot_rates(rows: list[dict[str, Any]], path: str | os.PathLike) -> Path:
    """Stacked safe / warning / collision bars per method, one panel per block."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    blocks = list(dict.fromkeys(r["difficulty"] for r in rows))
    fig, axes = plt.subplots(1, len(blocks), figsize=(4 + 2.2 * len(blocks), 3.6), squeeze=False)
    for ax, block in zip(axes[0], blocks):
        br = [r for r in rows if r["difficulty"] == block]
        names = [r["method"] for r in br]
        s = [r["success_rate"] or 0.0 for r in br]
        w = [r["warning_rate"] or 0.0 for r in br]
        c = [r["collision_rate"] or 0.0 for r in br]
        ax.bar(names, s, color="#4c9a2a", label="safe (success)")
        ax.bar(names, w, bottom=s, color="#f2b134", label="warning")
        ax.bar(names, c, bottom=[a + b for a, b in zip(s, w)], color="#c0392b", label="collision")
        for i, r in enumerate(br):
            ax.text(i, 1.02, f"goal {r['goal_reach_rate']:.1f}", ha="center", fontsize=8)
        ax.set_ylim(0, 1.12)
        ax.set_title(block)
        ax.set_ylabel("fraction of engaged steps")
    axes[0][0].legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)


def write_results(result: BenchResult, out_dir: str | os.PathLike, meta: dict[str, Any] | None = None) -> Path:
    """Write ``results.json`` (``{"rows": [...], "episodes": [...]}``), ``results.csv`` and ``results.png``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "results.csv", rows_to_csv(result.rows))
    plot_rates(result.rows, out / "results.png")
    # the JSON is written last: it carries the hashes of the renderings beside it, and its own
    write_json(out / "results.json", {"format": RESULTS_FORMAT, "version": RESULTS_VERSION, "meta": meta or {},
                                      "files": {n: file_sha256(out / n) for n in ("results.csv", "results.png")},
                                      "rows": result.rows, "episodes": result.episodes})
    return out


def read_results(path: str | os.PathLike) -> dict[str, Any]:
    """A ``results.json`` (verified: format, version, content hash)."""
    return read_json(path, RESULTS_FORMAT, RESULTS_VERSION, "benchmark results")
