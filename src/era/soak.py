"""``era soak``: refinement with the bank at capacity for a long stretch, watching for leaks and drift.

From the first episode every new entry replaces one (the bank starts full: capacity = its
size unless given), so the bank, the Ψ window and every per-episode structure have a fixed
size; what must stay flat is the process's resident memory and the decision latency. Each
episode is a real refinement episode (curriculum, reliability, growth, Ψ updates, the
durable transition log); the log's disk growth is reported beside the memory.
"""

from __future__ import annotations

import os
import resource
import time
from pathlib import Path
from typing import Any

import numpy as np

from .checkpoint import load
from .config import RefineConfig
from .io import save_figure, write_json
from .refine import RefineState, refine_episode
from .translog import TransitionLog

FORMAT, VERSION = "era-soak", 1


def resident_mb() -> float:
    """Current resident set size of this process (MB), from /proc; peak RSS where /proc is absent."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def soak(checkpoint: str | os.PathLike, episodes: int, out: str | os.PathLike, capacity: int | None = None,
         seed: int = 0, max_steps: int = 1000, progress: bool = True) -> dict[str, Any]:
    """Run ``episodes`` refinement episodes at capacity; per-episode memory and latency rows."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = load(checkpoint)
    cap = capacity or len(ckpt.bank)
    cfg = RefineConfig(episodes=episodes, save_every=episodes, seed=seed, max_steps=max_steps, capacity=cap)
    dim = ckpt.encoder.latent_dim
    state = RefineState(window_z=np.zeros((0, dim), np.float32), window_zn=np.zeros((0, dim), np.float32))
    log_path = out / "transitions.sqlite"
    for stale in out.glob("transitions.sqlite*"):
        stale.unlink()
    rows: list[dict[str, Any]] = []
    tic = time.perf_counter()
    with TransitionLog(log_path) as log:
        bar = tqdm(total=episodes, desc="soak", unit="episode", disable=not progress, dynamic_ncols=True)
        for _ in range(episodes):
            s = refine_episode(ckpt, cfg, state, log)
            rows.append({"episode": s["episode"], "steps": s["steps"], "bank_size": s["bank_size"],
                         "replaced": s["replaced"], "rss_mb": resident_mb(),
                         "decision_ms_p50": s["decision_ms_p50"], "decision_ms_p99": s["decision_ms_p99"],
                         "log_mb": sum(p.stat().st_size for p in out.glob("transitions.sqlite*")) / 1e6,
                         "elapsed_s": time.perf_counter() - tic})
            bar.update()
            bar.set_postfix(rss=f"{rows[-1]['rss_mb']:.0f}MB", p99=f"{rows[-1]['decision_ms_p99']:.2f}ms")
        bar.close()
    result = {"format": FORMAT, "version": VERSION, "checkpoint": str(checkpoint), "capacity": cap,
              "episodes": episodes, "rows": rows, "summary": summarise(rows)}
    write_json(out / "soak.json", result)
    plot_soak(rows, out / "soak.png")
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

    def stat(key: str) -> dict[str, float]:
        v = np.array([np.nan if r[key] is None else r[key] for r in body], float)
        ok = np.isfinite(v)
        slope = float(np.polyfit(ep[ok], v[ok], 1)[0] * 100) if ok.sum() > 1 else 0.0
        return {"start": float(np.nanmedian(v[:w])), "end": float(np.nanmedian(v[-w:])), "slope_per_100_episodes": slope}

    return {"warmup_episodes": warm, "window": w, "rss_mb": stat("rss_mb"), "decision_ms_p99": stat("decision_ms_p99"),
            "decision_ms_p50": stat("decision_ms_p50"), "bank_size": stat("bank_size")}


def plot_soak(rows: list[dict[str, Any]], path: str | os.PathLike) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [r["episode"] for r in rows]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 3.6))
    a1.plot(ep, [r["rss_mb"] for r in rows], label="resident memory (MB)")
    a1.set_xlabel("episode")
    a1.set_ylabel("MB")
    a1b = a1.twinx()
    a1b.plot(ep, [r["bank_size"] for r in rows], color="gray", ls="--", label="bank entries")
    a1b.set_ylabel("bank entries")
    a1.set_title("memory at capacity")
    a2.plot(ep, [r["decision_ms_p50"] for r in rows], label="p50")
    a2.plot(ep, [r["decision_ms_p99"] for r in rows], label="p99")
    a2.set_xlabel("episode")
    a2.set_ylabel("decision latency (ms)")
    a2.legend(fontsize=8)
    a2.set_title("decision latency per episode")
    fig.tight_layout()
    return save_figure(fig, path)


def format_soak(result: dict[str, Any]) -> str:
    s = result["summary"]
    lines = [f"soak: {result['episodes']} episodes at capacity {result['capacity']:,} (medians over "
             f"{s['window']} episodes, after {s['warmup_episodes']} warm-up episodes)",
             f"{'':<22}{'start':>10}{'end':>10}{'slope/100 ep':>14}"]
    for key, name in (("rss_mb", "resident memory (MB)"), ("decision_ms_p50", "decision p50 (ms)"),
                      ("decision_ms_p99", "decision p99 (ms)"), ("bank_size", "bank entries")):
        lines.append(f"{name:<22}{s[key]['start']:>10.3f}{s[key]['end']:>10.3f}{s[key]['slope_per_100_episodes']:>14.3f}")
    lines.append(f"transition log on disk: {result['rows'][-1]['log_mb']:.1f} MB" if result["rows"] else "")
    return "\n".join(lines)
