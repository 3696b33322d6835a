"""``auto`` retrieval: the cheapest index whose decisions are exact search's.

When an ``auto`` bank reaches ``IndexConfig.auto_threshold`` entries (and again each time it has
doubled since), :func:`choose_index` tries, one top-5 query at a time:

* exact search (what every other candidate is judged against),
* HNSW at the smallest ``efSearch``, and IVF-Flat at the smallest ``nprobe``, of :data:`LADDERS`
  that passes the bank's criterion (an index is no candidate if none does):

  - **decisions** (the bank's ``match``, set by ``era pretrain`` and by refinement:
    :func:`era.retrieval.index_match.decision_match`): at least :data:`MATCH_FLOOR` of a probe's
    decisions fly the same fused command as with exact search, within
    :data:`era.retrieval.index_match.MATCH_TOLERANCE`;
  - **recall**, for a bank alone: recall@5 against exact search (:func:`era.retrieval.index.recall_at_k`:
    duplicate latents tie) of at least :data:`RECALL_FLOOR`. Recall@5 is measured and reported
    either way; it decides only without a probe. It asks for far more than the decisions need:
    on the default ERA-0 (99,281 entries) recall@5 ≥ 0.99 took efSearch 512, while every decision
    of the probe matched from efSearch 32 on,

on :data:`QUERIES` of the bank's own latents with jitter (:func:`jittered_queries`: from a
twentieth to eight times the median coordinate spread, because decisions query from far off
the bank). The cheapest is chosen by a *count*, not a clock: the distance computations a query
costs (FAISS's own counters; a bank's size for exact search; IVF's centroids included), an HNSW
distance weighted by :data:`DISTANCE_COST` (its graph walk reads memory at random), so the choice
is the same however loaded the machine is when it is made. HNSW is preferred when within
:data:`MARGIN` of the cheapest (it keeps its cost as the bank grows; a scan does not). Each
candidate's median query time is measured and reported beside the count, but it decides nothing.
The choice (backend, its setting, bank size, recall, match rate) is cached in the checkpoint's
index file, so loading a checkpoint does not measure again.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any, Callable

import faiss
import numpy as np

from era.retrieval.index import ExactIndex, FaissIndex, recall_at_k

RECALL_FLOOR = 0.99
#: The share of a probe's decisions a candidate index must leave unchanged.
MATCH_FLOOR = 0.99
#: The cheapest wins, but HNSW is kept when within this fraction of it (HNSW grows best with the bank).
MARGIN = 0.5
#: What one distance computation costs, in units of one scanned distance: measured on a 99k-entry,
#: 128-dimensional bank here, a query spends 160-200 ns per HNSW distance (the graph walk included)
#: against 23-35 ns per distance of an exact or IVF scan.
DISTANCE_COST = {"exact": 1.0, "ivf": 1.0, "hnsw": 6.0}
QUERIES, WARMUP, K = 256, 32, 5
#: IVF is a candidate from this many inverted lists on (``IndexConfig.ivf_nlist``, capped at size/39).
IVF_MIN_LISTS = 64
#: Query jitter, in units of the bank's median coordinate standard deviation: from near entries
#: to as far as ERA's own flights query from (ERA-0 in the benchmark: nearest-entry d² median
#: 2.8, p90 25; latents jittered by 5 % sit at 0.0007, where HNSW looks far better than it is).
JITTER = (0.05, 1.0, 2.0, 4.0, 8.0)
#: The settings tried for each approximate index, cheapest first: the first reaching the floor counts.
LADDERS = {"hnsw": ("hnsw_ef_search", (16, 32, 64, 128, 256, 512, 1024)),
           "ivf": ("ivf_nprobe", (4, 8, 16, 32, 64, 128, 256))}


def jittered_queries(z: np.ndarray, n: int = QUERIES, seed: int = 0, jitter: tuple[float, ...] = JITTER
                     ) -> np.ndarray:
    """``n`` rows of ``z`` (sampled without replacement) plus N(0, σ²) jitter, σ cycling through
    ``jitter`` × the median coordinate standard deviation of ``z``."""
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(z), min(n, len(z)), replace=False)
    sd = float(np.sqrt(np.median(z.var(axis=0))))
    sigma = sd * np.resize(np.asarray(jitter, np.float64), len(pick))[:, None]
    return (z[pick] + sigma * rng.standard_normal((len(pick), z.shape[1]))).astype(np.float32)


def _set(index: Any, kind: str, value: int) -> None:
    if kind == "hnsw":
        index.index.hnsw.efSearch = value
    else:
        index.index.nprobe = min(value, index.index.nlist)


def distances_per_query(index: Any, kind: str, q: np.ndarray, k: int, z: np.ndarray) -> float:
    """Distance computations per query of ``index`` on ``q``, counted (deterministic for an index and queries)."""
    if kind == "exact":
        return float(len(z))
    stats = faiss.cvar.hnsw_stats if kind == "hnsw" else faiss.cvar.indexIVF_stats
    stats.reset()
    index.search(q, k, z)
    extra = index.index.nlist if kind == "ivf" else 0  # the coarse quantizer's centroid distances
    return float(stats.ndis) / len(q) + extra


def holds(choice: dict | None, size: int) -> bool:
    """Whether a choice measured on a bank still holds for it at ``size`` entries: until it has doubled since."""
    return choice is not None and isinstance(choice.get("size"), int) and choice["size"] <= size < 2 * choice["size"]


def choose_index(bank: Any, match: Callable[[Any], float] | None = None
                 ) -> tuple[dict[str, Any], FaissIndex | None, dict[str, Any]]:
    """Measure exact search, HNSW and IVF on ``bank`` (a :class:`era.retrieval.bank.KnowledgeBank`:
    its ``z``, ``dim`` and ``index_config``); ``match(index)``: the share of a probe's decisions the
    candidate index leaves unchanged (None: judge by recall@5). Returns ``(choice, index,
    measurement)``: the choice to cache (``backend``, ``setting`` and ``value`` — the IndexConfig
    field and the value it needs —, ``size``, ``recall_at_5``, ``match_rate``, ``criterion``), the
    built index if an approximate one won (else None), and what was measured (each candidate's
    setting, recall, match rate and median ms; not cached)."""
    z = bank.z
    cfg = bank.index_config
    k = min(K, len(z))
    q = jittered_queries(z)
    exact = ExactIndex(bank.dim, cfg)
    true_d = exact.search(q, k, z)[0]
    candidates: dict[str, Any] = {"exact": exact}
    measured: dict[str, Any] = {"exact": {"recall_at_5": 1.0, "match_rate": None if match is None else 1.0}}
    for kind, (field, ladder) in LADDERS.items():
        if kind == "ivf" and min(cfg.ivf_nlist, len(z) // 39) < IVF_MIN_LISTS:
            continue  # a few lists: a partitioned scan, no index
        index = FaissIndex(bank.dim, kind, cfg)
        index.reset(z)
        for value in ladder:
            _set(index, kind, value)
            index.cfg = replace(cfg, **{field: value})
            recall = recall_at_k(index.search(q, k, z)[1], q, z, true_d)
            rate = None if match is None else float(match(index))
            if (recall >= RECALL_FLOOR) if match is None else (rate >= MATCH_FLOOR):
                candidates[kind] = index
                measured[kind] = {"setting": field, "value": value, "recall_at_5": recall, "match_rate": rate}
                break
        else:
            measured[kind] = {"setting": field, "value": None, "recall_at_5": recall, "match_rate": rate}
    times = {name: np.empty(len(q)) for name in candidates}
    for i in range(-WARMUP, len(q)):  # interleaved, for the report: every candidate sees the same load
        qi = q[i % len(q): i % len(q) + 1]
        for name, index in candidates.items():
            tic = time.perf_counter()
            index.search(qi, k, z)
            if i >= 0:
                times[name][i] = time.perf_counter() - tic
    for name, t in times.items():
        measured[name]["p50_ms"] = float(np.median(t) * 1e3)
        measured[name]["distances_per_query"] = distances_per_query(candidates[name], name, q, k, z)
        measured[name]["cost"] = DISTANCE_COST[name] * measured[name]["distances_per_query"]
    best = min(candidates, key=lambda n: measured[n]["cost"])
    if "hnsw" in candidates and measured["hnsw"]["cost"] <= (1.0 + MARGIN) * measured[best]["cost"]:
        best = "hnsw"
    criterion = "recall" if match is None else "decisions"
    if best == "exact":
        return ({"backend": "exact", "setting": None, "value": None, "size": len(z), "recall_at_5": 1.0,
                 "match_rate": measured["exact"]["match_rate"], "criterion": criterion}, None, measured)
    m = measured[best]
    return ({"backend": best, "setting": m["setting"], "value": int(m["value"]), "size": len(z),
             "recall_at_5": float(m["recall_at_5"]), "match_rate": m["match_rate"], "criterion": criterion},
            candidates[best], measured)
