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

from era.artifacts.io import read_json, write_json, write_text
from era.artifacts.plots import pyplot, save_figure
from era.artifacts.tables import text_table
from era.config import replace
from era.eval.perf.soak import resident_mb
from era.eval.perf.timing import call_times, summary_ms
from era.retrieval.bank import SOURCE_EXPERT, KnowledgeBank
from era.retrieval.config import IndexConfig
from era.retrieval.index import jittered_queries
from era.retrieval.selection import retrieval_weights

QUERIES, K = 256, 5
FORMAT, VERSION = "era-scale", 2  # 2: index_mb, p99, the index settings per row


def queries_from(bank: KnowledgeBank, n: int = QUERIES, seed: int = 0) -> np.ndarray:
    """Sampled query latents: bank latents jittered from near to far off the bank, as ``auto``
    measures (:func:`era.retrieval.index.jittered_queries`)."""
    return jittered_queries(bank.z, n, seed)


def time_retrieval(bank: KnowledgeBank, q: np.ndarray, tau: float = 0.1) -> dict[str, float]:
    """Per-query latency (search + weighted aggregation) in ms over the queries, one at a time
    (after up to 30 warm-up searches)."""
    def retrieve(i: int) -> None:
        d, idx = bank.search(q[i : i + 1], K)
        w = retrieval_weights(d, bank.reliability[np.maximum(idx, 0)], tau)
        (w[..., None] * bank.action[np.maximum(idx, 0)]).sum(axis=1)

    return summary_ms(call_times(retrieve, len(q), min(30, len(q)), warm=lambda _: bank.search(q[:1], K)))


def memory_scan_ms(bank: KnowledgeBank, q: np.ndarray, repeats: int = 30) -> float:
    """Median time of one read of every latent (``z @ q``): the bandwidth floor of exact search."""
    z = bank.z
    return float(np.median(call_times(lambda i: z @ q[i % len(q)], repeats)) * 1e3)


def grow_bank(bank: KnowledgeBank, size: int, seed: int = 0) -> KnowledgeBank:
    """A synthetic bank of ``size`` entries: the real entries plus jittered copies of them (allocated
    once, so that a 10M-entry bank never holds two copies of its buffers)."""
    rng = np.random.default_rng(seed)
    n = len(bank)
    d_nn, _ = bank.search(bank.z[rng.choice(n, min(500, n), replace=False)], 2)
    jitter = 0.1 * float(np.sqrt(np.median(d_nn[:, 1]) / bank.dim))
    out = KnowledgeBank(bank.dim, "exact")
    out.reserve(max(size, n))
    out.add(bank.z, bank.action, bank.z_next, bank.source, bank.episode, bank.step, bank.reliability, bank.span)
    extra = size - n
    chunk = 200_000
    while extra > 0:
        m = min(chunk, extra)
        src = rng.integers(0, n, m)
        z = bank.z[src] + rng.normal(0.0, jitter, (m, bank.dim)).astype(np.float32)
        out.add(z, bank.action[src], z, SOURCE_EXPERT, -1, -1, bank.reliability[src])  # z_next unused here
        extra -= m
    return out


def scale_row(label: str, bank: KnowledgeBank, backends: tuple[str, ...], index: IndexConfig,
              q: np.ndarray, build_threads: int | None = None) -> list[dict[str, Any]]:
    """One row per backend for ``bank``: each index built in place on its entries (on
    ``build_threads`` FAISS threads, default every core), then searched on ``index.threads``;
    ``index_mb`` is the resident memory the build added (the index's own footprint)."""
    import faiss

    rows = []
    scan = memory_scan_ms(bank, q)
    own = (bank.backend, bank.index_config)
    for backend in backends:
        bank.reindex("exact")  # drop the previous index first, so its memory is not counted
        before = resident_mb()
        tic = time.perf_counter()
        bank.reindex(backend, replace(index, threads=build_threads or os.cpu_count() or 1))
        build = time.perf_counter() - tic
        index_mb = max(0.0, resident_mb() - before)
        faiss.omp_set_num_threads(index.threads)
        t = time_retrieval(bank, q)
        rows.append({"label": label, "bank_size": len(bank), "payload_mb": bank.payload_bytes / 1e6,
                     "backend": backend, "build_s": build, "index_mb": index_mb, **t,
                     "recall_at_5": bank.recall(q, K) if backend not in ("exact", "faiss-flat") else 1.0,
                     "memory_scan_ms": scan,
                     "load_average": os.getloadavg()[0],
                     "index": {k: getattr(index, k) for k in ("hnsw_m", "hnsw_ef_search", "ivf_nlist", "ivf_nprobe",
                                                              "ivf_train_per_list", "pq_m", "pq_bits", "rerank_factor")}})
    bank.reindex(*own)
    return rows


def measure_scale(checkpoints: list[tuple[str, KnowledgeBank]], sizes: tuple[int, ...],
                  backends: tuple[str, ...] = ("exact", "hnsw", "ivf"), index: IndexConfig | None = None,
                  progress: bool = True) -> list[dict[str, Any]]:
    """Rows for every checkpoint bank and every synthetic size (searches on one BLAS / FAISS
    thread; index builds on every core)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1, user_api="blas"):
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
        del grown  # before the next size is allocated
        bar.update()
    bar.close()
    return rows


def write_scale(rows: list[dict[str, Any]], checkpoints: list[Path], out: str | os.PathLike,
                figure: str = "scale.png") -> None:
    """``scale.json``, the Fig. 9 figure and ``scale.txt`` (the printed table) under ``out``."""
    out = Path(out)
    write_json(out / "scale.json", {"format": FORMAT, "version": VERSION, "checkpoints": [str(p) for p in checkpoints],
                                    "queries": QUERIES, "k": K, "rows": rows})
    plot_scale(rows, out / figure)
    write_text(out / "scale.txt", format_scale(rows))


def read_scale(path: str | os.PathLike) -> dict[str, Any]:
    """A ``scale.json`` (verified: format, version 1 or 2, content hash)."""
    return read_json(path, FORMAT, (1, VERSION), "scalability report")


#: The printed table's columns: (header, width).
SCALE_COLUMNS = (("bank", 20), ("size", 11), ("payload MB", 12), ("backend", 10), ("build s", 9), ("index MB", 10),
                 ("mean ms", 9), ("p50 ms", 9), ("p99 ms", 9), ("recall@5", 10), ("scan ms", 9))


def format_scale(rows: list[dict[str, Any]]) -> str:
    """The printed Table V: one line per bank and backend."""
    body = [[r["label"], f"{r['bank_size']:,}", f"{r['payload_mb']:.2f}", r["backend"], f"{r['build_s']:.2f}",
             "-" if r.get("index_mb") is None else f"{r['index_mb']:.1f}",  # absent from version-1 reports
             f"{r['mean_ms']:.3f}", f"{r['p50_ms']:.3f}", f"{r.get('p99_ms', float('nan')):.3f}",
             f"{r['recall_at_5']:.3f}", f"{r['memory_scan_ms']:.3f}"] for r in rows]
    return "\n".join(text_table([h for h, _ in SCALE_COLUMNS], body, widths=[w for _, w in SCALE_COLUMNS], sep="",
                                rule=True))


def plot_scale(rows: list[dict[str, Any]], path: str | os.PathLike) -> Path:
    """Fig. 9: retrieval latency (left axis, one line per backend) and payload memory (right)."""
    plt = pyplot()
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
