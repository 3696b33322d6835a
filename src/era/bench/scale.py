"""``era scale`` (the paper's Table V and Fig. 9): bank size against memory, latency and recall.

For every refinement checkpoint of a run and for synthetic banks grown from a real one (its
latents replicated with Gaussian jitter of a tenth of the typical nearest-neighbour gap, so the
growth stays clustered like real experience), retrieval is timed per query over N = 256 sampled
query latents (bank latents jittered from near to far off the bank, as ``auto`` measures) — top-5
search plus the weighted aggregation of the retrieved actions — and every
approximate index reports its recall@5 against exact search on the same queries. A memory scan
of the same latents (one pass, ``z @ q``) gives the bandwidth bound the exact mode is held to.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..bank import SOURCE_EXPERT, KnowledgeBank, retrieval_weights
from ..config import IndexConfig
from ..io import save_figure

QUERIES, K = 256, 5
FORMAT, VERSION = "era-scale", 1


def queries_from(bank: KnowledgeBank, n: int = QUERIES, seed: int = 0) -> np.ndarray:
    """Sampled query latents: bank latents jittered from near to far off the bank, as ``auto``
    measures (:func:`era.index_choice.jittered_queries`)."""
    from ..index_choice import jittered_queries

    return jittered_queries(bank.z, n, seed)


def time_retrieval(bank: KnowledgeBank, q: np.ndarray, tau: float = 0.1) -> dict[str, float]:
    """Per-query latency (search + weighted aggregation) in ms over the queries, one at a time."""
    t = np.empty(len(q))
    for _ in range(min(30, len(q))):  # warm-up
        bank.search(q[:1], K)
    for i in range(len(q)):
        tic = time.perf_counter()
        d, idx = bank.search(q[i : i + 1], K)
        w = retrieval_weights(d, bank.reliability[np.maximum(idx, 0)], tau)
        (w[..., None] * bank.action[np.maximum(idx, 0)]).sum(axis=1)
        t[i] = time.perf_counter() - tic
    t *= 1e3
    return {"mean_ms": float(t.mean()), "p50_ms": float(np.median(t)), "p95_ms": float(np.percentile(t, 95)),
            "p99_ms": float(np.percentile(t, 99))}


def memory_scan_ms(bank: KnowledgeBank, q: np.ndarray, repeats: int = 30) -> float:
    """Median time of one read of every latent (``z @ q``): the bandwidth floor of exact search."""
    z = bank.z
    t = []
    for i in range(repeats):
        tic = time.perf_counter()
        z @ q[i % len(q)]
        t.append(time.perf_counter() - tic)
    return float(np.median(t) * 1e3)


def grow_bank(bank: KnowledgeBank, size: int, seed: int = 0) -> KnowledgeBank:
    """A synthetic bank of ``size`` entries: the real entries plus jittered copies of them."""
    rng = np.random.default_rng(seed)
    n = len(bank)
    d_nn, _ = bank.search(bank.z[rng.choice(n, min(500, n), replace=False)], 2)
    jitter = 0.1 * float(np.sqrt(np.median(d_nn[:, 1]) / bank.dim))
    out = KnowledgeBank(bank.dim, "exact")
    out.add(bank.z, bank.action, bank.z_next, bank.source, bank.episode, bank.step, bank.reliability)
    extra = size - n
    chunk = 200_000
    while extra > 0:
        m = min(chunk, extra)
        src = rng.integers(0, n, m)
        z = bank.z[src] + rng.normal(0.0, jitter, (m, bank.dim)).astype(np.float32)
        out.add(z, bank.action[src], bank.z_next[src], SOURCE_EXPERT, -1, -1, bank.reliability[src])
        extra -= m
    return out


def scale_row(label: str, bank: KnowledgeBank, backends: tuple[str, ...], index: IndexConfig,
              q: np.ndarray) -> list[dict[str, Any]]:
    rows = []
    scan = memory_scan_ms(bank, q)
    for backend in backends:
        tic = time.perf_counter()
        b = bank if backend == bank.backend else bank.with_backend(backend, index)
        build = time.perf_counter() - tic
        t = time_retrieval(b, q)
        rows.append({"label": label, "bank_size": len(bank), "payload_mb": bank.payload_bytes / 1e6,
                     "backend": backend, "build_s": build, **t,
                     "recall_at_5": b.recall(q, K) if backend not in ("exact", "faiss-flat") else 1.0,
                     "memory_scan_ms": scan})
    return rows


def measure_scale(checkpoints: list[tuple[str, KnowledgeBank]], sizes: tuple[int, ...],
                  backends: tuple[str, ...] = ("exact", "hnsw", "ivf"), index: IndexConfig | None = None,
                  progress: bool = True) -> list[dict[str, Any]]:
    """Rows for every checkpoint bank and every synthetic size (one BLAS / FAISS thread)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return _measure_scale(checkpoints, sizes, backends, index, progress)


def _measure_scale(checkpoints, sizes, backends, index, progress) -> list[dict[str, Any]]:
    from tqdm import tqdm

    index = index or IndexConfig(threads=1)
    rows: list[dict[str, Any]] = []
    work = [(label, bank) for label, bank in checkpoints]
    base = checkpoints[-1][1] if checkpoints else None
    bar = tqdm(total=len(work) + len(sizes), desc="scale", unit="bank", disable=not progress, dynamic_ncols=True)
    for label, bank in work:
        rows += scale_row(label, bank, backends, index, queries_from(bank))
        bar.update()
    for size in sizes:
        if base is None:
            break
        grown = grow_bank(base, size)
        rows += scale_row(f"synthetic {size:,}", grown, backends, index, queries_from(grown))
        bar.update()
    bar.close()
    return rows


def write_scale(rows: list[dict[str, Any]], checkpoints: list[Path], out: str | os.PathLike,
                figure: str = "scale.png") -> None:
    """``scale.json``, the Fig. 9 figure and ``scale.txt`` (the printed table) under ``out``."""
    from ..io import write_json, write_text

    out = Path(out)
    write_json(out / "scale.json", {"format": FORMAT, "version": VERSION, "checkpoints": [str(p) for p in checkpoints],
                                    "queries": QUERIES, "k": K, "rows": rows})
    plot_scale(rows, out / figure)
    write_text(out / "scale.txt", format_scale(rows))


def read_scale(path: str | os.PathLike) -> dict[str, Any]:
    from ..io import read_json

    return read_json(path, FORMAT, VERSION, "scalability report")


def format_scale(rows: list[dict[str, Any]]) -> str:
    head = f"{'bank':<20}{'size':>10}{'payload MB':>12}{'backend':>10}{'build s':>9}{'mean ms':>9}{'p50 ms':>9}" \
           f"{'p95 ms':>9}{'recall@5':>10}{'scan ms':>9}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['label']:<20}{r['bank_size']:>10,}{r['payload_mb']:>12.2f}{r['backend']:>10}{r['build_s']:>9.2f}"
                     f"{r['mean_ms']:>9.3f}{r['p50_ms']:>9.3f}{r['p95_ms']:>9.3f}{r['recall_at_5']:>10.3f}"
                     f"{r['memory_scan_ms']:>9.3f}")
    return "\n".join(lines)


def plot_scale(rows: list[dict[str, Any]], path: str | os.PathLike) -> Path:
    """Fig. 9: retrieval latency (left axis, one line per backend) and payload memory (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for backend in dict.fromkeys(r["backend"] for r in rows):
        rs = sorted((r for r in rows if r["backend"] == backend), key=lambda r: r["bank_size"])
        ax.plot([r["bank_size"] for r in rs], [r["mean_ms"] for r in rs], marker="o", label=f"{backend} mean latency")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("bank size (entries)")
    ax.set_ylabel("retrieval latency per query (ms)")
    ax2 = ax.twinx()
    sizes = sorted({(r["bank_size"], r["payload_mb"]) for r in rows})
    ax2.plot([s for s, _ in sizes], [m for _, m in sizes], color="gray", ls="--", marker="s", label="payload memory")
    ax2.set_ylabel("payload memory (MB)")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper left")
    ax.set_title("knowledge-bank scalability")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)
