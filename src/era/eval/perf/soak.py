"""``era soak``: refinement with the bank at capacity for a long stretch, watching for leaks and drift.

From the first episode every new entry replaces one (the bank starts full: capacity = its
size unless given), so the bank, the Ψ window and every per-episode structure have a fixed
size; what must stay flat is the process's resident memory and the decision latency. Each
episode is a real refinement episode (curriculum, reliability, growth, Ψ updates, the
durable transition log); the log's disk growth is reported beside the memory. A soak runs a
number of episodes or, given ``minutes``, for a wall-clock time (``minutes=60``: one hour), on the
checkpoint's own retrieval backend or another (``index="hnsw"``), whose tombstones (replaced
entries still in a FAISS index until it is compacted) are recorded per episode.
"""

from __future__ import annotations

import os
import resource
import time
from pathlib import Path
from typing import Any

import numpy as np

from era.artifacts.io import write_json
from era.artifacts.plots import pyplot, save_figure
from era.artifacts.tables import text_table
from era.artifacts.translog import TransitionLog
from era.errors import InputError
from era.retrieval.checkpoint import load
from era.retrieval.config import INDEX_KINDS
from era.train.refine.config import RefineConfig
from era.train.refine.run import refine_episode
from era.train.refine.state import RefineState

FORMAT, VERSION = "era-soak", 2  # 2: index, minutes, max_episodes, wall_s; rows' tombstones


def _load() -> float | None:
    """The machine's 1-minute load average (a latency figure means little without it)."""
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return None


def resident_mb() -> float:
    """Current resident set size of this process (MB), from /proc; peak RSS where /proc is absent."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def soak(checkpoint: str | os.PathLike, episodes: int | None, out: str | os.PathLike, capacity: int | None = None,
         seed: int = 0, max_steps: int = 1000, progress: bool = True, index: str | None = None,
         minutes: float | None = None) -> dict[str, Any]:
    """Refinement episodes at capacity; per-episode memory and latency rows.

    Args:
        episodes: episodes to run; with ``minutes``, the most to run (None: no limit).
        index: retrieval backend (e.g. ``"hnsw"``); None keeps the checkpoint's own.
        minutes: if given, run until this much wall time has passed, checked after each
            episode (at least one runs, and the last may overrun by one episode's length).
    """
    from tqdm import tqdm

    if episodes is None and minutes is None:
        raise InputError("episodes: give a number of episodes, minutes, or both")
    if episodes is not None and not (isinstance(episodes, (int, np.integer)) and episodes >= 1):
        raise InputError(f"episodes: expected an integer >= 1 (or None with minutes), got {episodes!r}")
    if minutes is not None and not (isinstance(minutes, (int, float)) and np.isfinite(minutes) and minutes > 0):
        raise InputError(f"minutes: expected a finite number > 0, got {minutes!r}")
    if index is not None and index not in INDEX_KINDS:
        raise InputError(f"index: expected one of {', '.join(INDEX_KINDS)}, got {index!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = load(checkpoint, backend=index)
    cap = capacity or len(ckpt.bank)
    n_max = int(episodes) if episodes is not None else 0  # RefineConfig: 0 episodes = no planned length
    cfg = RefineConfig(episodes=n_max, save_every=max(1, n_max), seed=seed, max_steps=max_steps, capacity=cap)
    dim = ckpt.encoder.latent_dim
    state = RefineState(window_z=np.zeros((0, dim), np.float32), window_zn=np.zeros((0, dim), np.float32))
    log_path = out / "transitions.sqlite"
    for stale in out.glob("transitions.sqlite*"):
        stale.unlink()
    rows: list[dict[str, Any]] = []
    tic = time.perf_counter()

    def more() -> bool:
        if episodes is not None and len(rows) >= episodes:
            return False
        return minutes is None or not rows or time.perf_counter() - tic < minutes * 60.0

    with TransitionLog(log_path) as log:
        bar = tqdm(total=episodes, desc="soak", unit="episode", disable=not progress, dynamic_ncols=True)
        while more():
            s = refine_episode(ckpt, cfg, state, log)
            rows.append({"episode": s["episode"], "steps": s["steps"], "bank_size": s["bank_size"],
                         "replaced": s["replaced"], "tombstones": ckpt.bank.tombstones, "rss_mb": resident_mb(),
                         "decision_ms_p50": s["decision_ms_p50"], "decision_ms_p99": s["decision_ms_p99"],
                         "log_mb": sum(p.stat().st_size for p in out.glob("transitions.sqlite*")) / 1e6,
                         "elapsed_s": time.perf_counter() - tic, "load_1min": _load()})
            bar.update()
            p99 = rows[-1]["decision_ms_p99"]
            bar.set_postfix(rss=f"{rows[-1]['rss_mb']:.0f}MB", p99="-" if p99 is None else f"{p99:.2f}ms")
        bar.close()
    result = {"format": FORMAT, "version": VERSION, "checkpoint": str(checkpoint), "capacity": cap,
              "index": ckpt.bank.backend, "episodes": len(rows), "max_episodes": None if episodes is None else int(episodes),
              "minutes": None if minutes is None else float(minutes),
              "wall_s": time.perf_counter() - tic, "rows": rows, "summary": summarise(rows)}
    write_json(out / "soak.json", result)
    plot_soak(rows, out / "soak.png", title=f"soak at capacity {cap:,}, {ckpt.bank.backend} retrieval")
    return result


def summarise(rows: list[dict[str, Any]], window: int = 10) -> dict[str, Any]:
    """Start and end values (medians over ``window`` episodes) and the least-squares slope per
    100 episodes, after a warm-up of the first fifth of the run (allocator, caches and the Ψ
    window filling up), for memory, latency and bank size."""
    n = len(rows)
    warm = n // 5
    body = rows[warm:]
    w = max(1, min(window, len(body) // 2 or 1))
    ep = np.array([r["episode"] for r in body], float)

    def median(v: np.ndarray) -> float | None:  # None where no episode has a value (no decision made)
        v = v[np.isfinite(v)]
        return float(np.median(v)) if v.size else None

    def stat(key: str) -> dict[str, float | None]:
        v = np.array([np.nan if r[key] is None else r[key] for r in body], float)
        ok = np.isfinite(v)
        slope = float(np.polyfit(ep[ok], v[ok], 1)[0] * 100) if ok.sum() > 1 else 0.0
        return {"start": median(v[:w]), "end": median(v[-w:]), "slope_per_100_episodes": slope}

    return {"warmup_episodes": warm, "window": w, "rss_mb": stat("rss_mb"), "decision_ms_p99": stat("decision_ms_p99"),
            "decision_ms_p50": stat("decision_ms_p50"), "bank_size": stat("bank_size")}


def plot_soak(rows: list[dict[str, Any]], path: str | os.PathLike, title: str = "soak at capacity") -> Path:
    """Memory (with bank entries and index tombstones) and decision latency per episode."""
    plt = pyplot()
    ep = [r["episode"] for r in rows]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 3.8))
    lines = a1.plot(ep, [r["rss_mb"] for r in rows], label="resident memory (MB)")
    lines += a1.plot(ep, [r["log_mb"] for r in rows], color="tab:green", label="transition log on disk (MB)")
    a1.set_xlabel("refinement episode (count)")
    a1.set_ylabel("memory (MB)")
    a1b = a1.twinx()
    lines += a1b.plot(ep, [r["bank_size"] for r in rows], color="gray", ls="--", label="bank entries")
    lines += a1b.plot(ep, [r.get("tombstones", 0) for r in rows], color="tab:red", ls=":", label="index tombstones")
    a1b.set_ylabel("entries (count)")
    a1.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="center right")
    a1.set_title("memory at capacity")
    a2.plot(ep, [r["decision_ms_p50"] for r in rows], label="p50")
    a2.plot(ep, [r["decision_ms_p99"] for r in rows], label="p99")
    a2.set_xlabel("refinement episode (count)")
    a2.set_ylabel("decision latency (ms)")
    a2.legend(fontsize=8)
    a2.set_title("decision latency per episode")
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


def format_soak(result: dict[str, Any]) -> str:
    """The printed summary: start, end and slope of memory, latency and bank size."""
    s = result["summary"]
    num = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    body = [[name, num(s[key]["start"]), num(s[key]["end"]), num(s[key]["slope_per_100_episodes"])]
            for key, name in (("rss_mb", "resident memory (MB)"), ("decision_ms_p50", "decision p50 (ms)"),
                              ("decision_ms_p99", "decision p99 (ms)"), ("bank_size", "bank entries"))]
    lines = [f"soak: {result['episodes']} episodes at capacity {result['capacity']:,}, {result.get('index')} "
             f"retrieval, {result.get('wall_s', 0.0) / 60:.1f} min (medians over "
             f"{s['window']} episodes, after {s['warmup_episodes']} warm-up episodes)",
             *text_table(["", "start", "end", "slope/100 ep"], body, widths=(22, 10, 10, 14), sep="")]
    lines.append(f"transition log on disk: {result['rows'][-1]['log_mb']:.1f} MB" if result["rows"] else "")
    return "\n".join(lines)
