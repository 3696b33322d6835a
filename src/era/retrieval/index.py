"""The bank's index backends, all with FAISS's shape: ``search(q [B,D], k, z) -> (d² [B,k], rows [B,k])``.

``exact`` is brute force with :func:`faiss.knn` (FAISS's SIMD scan with a heap, or its BLAS path
for large batches), ``faiss-flat`` (``IndexFlatL2``) the same scan in an index, and ``ivf``
IVF-Flat with the lists it probes chosen here; for these three FAISS only proposes candidates:
:func:`exact_top` recomputes their squared distances in float64 from the float32 latents (summed
over the dimension in index order, rounded to float32), orders them by (distance, bank row) and
asks FAISS for more wherever its float32 error could have hidden a nearer entry. So their
distances and neighbours are the same on every CPU (FAISS's own float32 sums are not: its BLAS
path and its SIMD scan sum in other orders), and :mod:`era.retrieval.compiled`'s scan gives the
same bits. ``hnsw``, ``ivf``, ``ivf-pq``, ``hnsw-sq8`` (8-bit codes per dimension)
and ``sq-fp16`` (float16 codes) trade recall for speed or memory; ``ivf-pq`` and ``hnsw-sq8`` are
re-ranked exactly on the float32 latents.

Replacing an entry costs O(1) amortised: ``exact`` scans the latents themselves; a FAISS index
gets the new latent under a fresh internal id and a tombstone on the old one (a bitmap the search
skips through FAISS's ``IDSelectorBitmap``, and a map internal id -> bank row), and is rebuilt
once tombstones exceed ``IndexConfig.compact_tombstones`` of the live entries.

``auto`` retrieval: the cheapest index whose decisions are exact search's.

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

import numpy as np

from era.errors import InputError
from era.retrieval.config import IndexConfig

HNSW_KINDS = ("hnsw", "hnsw-sq8")
#: Indexes over compressed codes: their top ``k · rerank_factor`` candidates are re-ranked exactly.
RERANKED_KINDS = ("ivf-pq", "hnsw-sq8")
#: FAISS indexes whose candidates :func:`exact_top` re-ranks exactly (``ivf``: over the lists :meth:`FaissIndex.probes` picks).
EXACT_TOP_KINDS = ("faiss-flat", "ivf")


def recall_at_k(found: np.ndarray, q: np.ndarray, z: np.ndarray, true_d: np.ndarray) -> float:
    """recall@k: the share of each query's k nearest entries that ``found`` [Q,k] holds, an entry
    exactly as near as the k-th nearest counting as one of them (banks hold duplicate latents,
    whose order among equals is arbitrary). Distances of ``found`` are recomputed exactly from
    ``z``; ``true_d`` [Q,k] are exact search's squared distances."""
    safe = np.maximum(found, 0)
    diff = z[safe].astype(np.float64) - q[:, None, :].astype(np.float64)
    d = np.einsum("qkd,qkd->qk", diff, diff)
    kth = true_d[:, -1:].astype(np.float64)
    near = (found >= 0) & (d <= kth * (1 + 1e-5) + 1e-9)
    return float(np.minimum(near.sum(axis=1), true_d.shape[1]).sum() / true_d.size)


def exact_recall(found: np.ndarray, q: np.ndarray, z: np.ndarray, cfg: IndexConfig) -> float:
    """:func:`recall_at_k` of ``found`` [Q,k] against exact search of ``q`` [Q,D] over ``z``."""
    return recall_at_k(found, q, z, ExactIndex(z.shape[1], cfg).search(q, found.shape[1], z)[0])


def probe_queries(z: np.ndarray, seed: int = 0) -> np.ndarray:
    """A recall check's queries: up to 256 of the latents ``z`` (seeded), each jittered by N(0, 10⁻⁶)."""
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(z), min(256, len(z)), replace=False)
    return z[pick] + rng.normal(0.0, 1e-3, (len(pick), z.shape[1])).astype(np.float32)


#: Extra candidates FAISS proposes beyond k (doubled where they may not hold the exact top k) ...
TIE_MARGIN = 8
#: ... judged by FAISS's float32 error: its distance of its last candidate within this relative
#: slack of the exact k-th, plus this times ``2‖q‖² + 2d_k + 1`` (the BLAS expansion's cancellation).
SLACK_RTOL, SLACK_ATOL = 1e-4, 1e-5


def exact_distances(q: np.ndarray, z: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Squared L2 [n,c] float32 from ``q`` [n,D] to ``z[rows]`` (``rows`` [n,c], -1: inf): the float32 latents'
    differences squared and summed over the dimension in float64, in index order (a reduction over the
    first axis, which NumPy takes element by element in order), rounded to float32."""
    t = np.ascontiguousarray(np.moveaxis(z[np.maximum(rows, 0)], -1, 0), np.float64)  # [D,n,c]
    t -= np.asarray(q, np.float64).T[:, :, None]
    np.multiply(t, t, out=t)
    d = t.sum(axis=0).astype(np.float32)
    d[rows < 0] = np.inf
    return d


def exact_top(q: np.ndarray, z: np.ndarray, k: int, candidates: Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]],
              limit: int) -> tuple[np.ndarray, np.ndarray]:
    """The k entries nearest each query by :func:`exact_distances`, ties by bank row (-1 / inf: missing), among
    ``candidates(query rows, kk)`` -> (float32 distances, bank rows; -1 missing) [m,kk], ``kk`` doubled (up to
    ``limit``) for the queries whose kk-th candidate FAISS put within its float32 error of the exact k-th."""
    n = len(q)
    out_d, out_i = np.full((n, k), np.inf, np.float32), np.full((n, k), -1, np.int64)
    todo, kk = np.arange(n), min(limit, k + TIE_MARGIN)
    while len(todo):
        fd, fi = candidates(todo, kk)
        fi = np.asarray(fi, np.int64)
        d = exact_distances(q[todo], z, fi)
        order = np.lexsort((np.where(fi >= 0, fi, np.iinfo(np.int64).max), d), axis=1)[:, :k]
        dk, ik = np.take_along_axis(d, order, axis=1), np.take_along_axis(fi, order, axis=1)
        out_d[todo, : dk.shape[1]], out_i[todo, : ik.shape[1]] = dk, ik
        if kk >= limit:
            break
        kth = dk[:, -1].astype(np.float64)
        qq = np.einsum("nd,nd->n", q[todo].astype(np.float64), q[todo])
        more = (fi[:, -1] >= 0) & (np.asarray(fd[:, -1], np.float64)
                                   <= kth * (1 + SLACK_RTOL) + SLACK_ATOL * (2 * qq + 2 * kth + 1))
        todo, kk = todo[more], min(limit, 2 * kk)
    return out_d, out_i


class ExactIndex:
    """Brute force with :func:`faiss.knn`, one pass over the latents (FAISS's SIMD scan with a heap,
    or its BLAS path for large batches), then the candidates ordered by distance, ties by bank row."""

    def __init__(self, dim: int, cfg: IndexConfig):
        import faiss

        faiss.omp_set_num_threads(cfg.threads)  # one thread: a single query's scan is memory-bound
        self.dim = dim

    def reset(self, z: np.ndarray) -> None:
        pass

    def add(self, z_new: np.ndarray) -> None:
        pass

    def replace(self, row: int, z_row: np.ndarray, z: np.ndarray) -> None:
        pass

    def search(self, q: np.ndarray, k: int, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import faiss

        return exact_top(q, z, k, lambda rows, kk: faiss.knn(q[rows], z, kk), len(z))


class FaissIndex:
    """A FAISS index kept in step with the bank: built on the first rows, grown by ``add``.

    Until the first replacement internal ids are bank rows. From it on, ``rows`` maps internal
    id -> bank row (-1: a tombstone), ``ids`` bank row -> internal id, and ``live`` is the bitmap
    of live internal ids that searches filter through; ``reset`` (a rebuild) returns to the identity.
    """

    def __init__(self, dim: int, kind: str, cfg: IndexConfig):
        import faiss

        faiss.omp_set_num_threads(cfg.threads)
        self.dim, self.kind, self.cfg = dim, kind, cfg
        self.index = None
        self.builds = 0  # full (re)builds of the index, for tests and diagnostics
        self._identity()

    def _identity(self) -> None:
        self.rows = self.ids = self.live = None  # None: internal id == bank row, no tombstones
        self.dead = 0
        self._params = None

    def _make(self, z: np.ndarray):
        import faiss

        self.builds += 1
        cfg, d = self.cfg, self.dim
        if self.kind == "faiss-flat":
            return faiss.IndexFlatL2(d)
        if self.kind in HNSW_KINDS:
            if self.kind == "hnsw":
                index = faiss.IndexHNSWFlat(d, cfg.hnsw_m)
            else:  # 8-bit codes, each dimension's range trained on the first rows (re-ranked exactly)
                index = faiss.IndexHNSWSQ(d, faiss.ScalarQuantizer.QT_8bit, cfg.hnsw_m)
                index.train(np.ascontiguousarray(z, dtype=np.float32))
            index.hnsw.efConstruction = cfg.hnsw_ef_construction
            index.hnsw.efSearch = cfg.hnsw_ef_search
            return index
        if self.kind == "sq-fp16":
            return faiss.IndexScalarQuantizer(d, faiss.ScalarQuantizer.QT_fp16)
        nlist = max(1, min(cfg.ivf_nlist, len(z) // 39))
        quantizer = faiss.IndexFlatL2(d)
        if self.kind == "ivf":
            index = faiss.IndexIVFFlat(quantizer, d, nlist)
        else:
            if d % cfg.pq_m:
                raise InputError(f"pq_m: {cfg.pq_m} does not divide the latent dimension {d}")
            index = faiss.IndexIVFPQ(quantizer, d, nlist, cfg.pq_m, cfg.pq_bits)
        index.cp.max_points_per_centroid = cfg.ivf_train_per_list
        index.train(z)
        index.nprobe = min(cfg.ivf_nprobe, nlist)
        self._quantizer = quantizer  # the index only borrows it
        return index

    @property
    def size(self) -> int:
        """Live entries (bank rows) the index holds."""
        return 0 if self.index is None else self.index.ntotal - self.dead

    def reset(self, z: np.ndarray) -> None:
        """Rebuild from the bank's latents: internal ids are bank rows again, no tombstones."""
        self.index = None
        self._identity()
        if len(z):
            self.add(z)

    def _reserve(self, n_ids: int, n_rows: int) -> None:
        """Room for ``n_ids`` internal ids and ``n_rows`` bank rows (grown geometrically)."""
        if n_ids > len(self.rows):
            cap = max(n_ids, int(len(self.rows) * 1.5) + 64)
            self.rows = np.concatenate([self.rows, np.full(cap - len(self.rows), -1, np.int64)])
            self.live = np.concatenate([self.live, np.zeros((cap + 7) // 8 - len(self.live), np.uint8)])
            self._params = None  # the selector points into the old bitmap
        if n_rows > len(self.ids):
            cap = max(n_rows, int(len(self.ids) * 1.5) + 64)
            self.ids = np.concatenate([self.ids, np.full(cap - len(self.ids), -1, np.int64)])

    def _set_map(self, rows: np.ndarray) -> None:
        """Take ``rows`` (internal id -> bank row, -1 dead) as the map, with ``ids`` and ``live``
        derived from it."""
        n_ids = len(rows)
        self.rows, self.ids, self.live = np.full(0, -1, np.int64), np.full(0, -1, np.int64), np.zeros(0, np.uint8)
        self._params = None
        alive = np.flatnonzero(rows >= 0)
        self._reserve(n_ids, len(alive))
        self.rows[:n_ids] = rows
        self.ids[rows[alive]] = alive
        self.live[: (n_ids + 7) // 8] = np.packbits(rows >= 0, bitorder="little")
        self.dead = n_ids - len(alive)

    def add(self, z_new: np.ndarray) -> None:
        if self.index is None:
            self.index = self._make(z_new)
        if self.rows is not None:  # new rows after the live ones, under fresh internal ids
            first_id, first_row, n = self.index.ntotal, self.size, len(z_new)
            self._reserve(first_id + n, first_row + n)
            new = np.arange(first_id, first_id + n)
            self.rows[new], self.ids[first_row: first_row + n] = np.arange(first_row, first_row + n), new
            np.bitwise_or.at(self.live, new >> 3, (1 << (new & 7)).astype(np.uint8))
        self.index.add(np.ascontiguousarray(z_new, dtype=np.float32))
        self._tune()

    def replace(self, row: int, z_row: np.ndarray, z: np.ndarray) -> None:
        """Bank row ``row`` now holds ``z_row`` (``z``: all the bank's latents, the new one
        included): tombstone its old internal id, add the new latent under a fresh one, and
        rebuild once tombstones exceed ``compact_tombstones`` of the live entries."""
        if self.rows is None:  # the first replacement since a (re)build: start the map
            self._set_map(np.arange(self.index.ntotal, dtype=np.int64))
        old = int(self.ids[row])
        self.rows[old] = -1
        self.live[old >> 3] &= np.uint8(~(1 << (old & 7)) & 0xFF)
        self.dead += 1
        if self.dead > self.cfg.compact_tombstones * len(z):
            self.reset(z)
            return
        new = self.index.ntotal
        self._reserve(new + 1, row + 1)
        self.rows[new], self.ids[row] = row, new
        self.live[new >> 3] |= np.uint8(1 << (new & 7))
        self.index.add(np.ascontiguousarray(z_row, dtype=np.float32).reshape(1, -1))
        self._tune()

    def _search_params(self):
        """FAISS search parameters that skip tombstones (built once per bitmap buffer), with this
        index's own efSearch / nprobe, which parameters would otherwise override."""
        import faiss

        if self._params is None:
            sel = faiss.IDSelectorBitmap(len(self.live), faiss.swig_ptr(self.live))
            if self.kind in HNSW_KINDS:
                params = faiss.SearchParametersHNSW(sel=sel)
            elif self.kind in ("ivf", "ivf-pq"):
                params = faiss.SearchParametersIVF(sel=sel, nprobe=self.index.nprobe)
            else:
                params = faiss.SearchParameters(sel=sel)
            self._params = (params, sel, self.live)  # the bitmap and selector must outlive the parameters
            self._tune()
        return self._params[0]

    def _tune(self) -> None:
        """HNSW: efSearch scaled by ids / live ids, since tombstones still take places in the
        candidate list and would otherwise leave fewer for live entries (recall kept)."""
        if self.kind in HNSW_KINDS and self._params is not None:
            self._params[0].efSearch = -(-self.index.hnsw.efSearch * self.index.ntotal // max(self.size, 1))

    def probes(self, q: np.ndarray) -> np.ndarray:
        """IVF: the lists [n, nprobe] each query probes: the nearest centroids by squared L2 in float64
        (``‖q‖² + ‖c‖² − 2q·c``) rounded to float32, ties by list."""
        ivf, nprobe = self._ivf()
        cached = getattr(self, "_centroids", None)
        if cached is None or cached[0] is not self.index:
            c = np.ascontiguousarray(ivf.quantizer.reconstruct_n(0, ivf.nlist), np.float64)
            self._centroids = cached = (self.index, c, np.einsum("ld,ld->l", c, c))
        _, c, cc = cached
        q64 = np.asarray(q, np.float64)
        d = (np.einsum("nd,nd->n", q64, q64)[:, None] + cc[None, :] - 2.0 * (q64 @ c.T)).astype(np.float32)
        return np.argsort(d, axis=1, kind="stable")[:, :nprobe]  # stable: ties by list

    def _ivf(self) -> tuple[Any, int]:
        import faiss

        return faiss.extract_index_ivf(self.index), self.nprobe

    @property
    def nprobe(self) -> int:
        """IVF-Flat: the lists a search probes now (a search with tombstones takes its parameters' nprobe)."""
        ivf = self.index
        nprobe = self._params[0].nprobe if (self.rows is not None and self._params is not None) else ivf.nprobe
        return int(min(nprobe, ivf.nlist))

    def _candidates(self, q: np.ndarray, kk: int, lists: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """FAISS's kk nearest (float32 distances, bank rows; -1 missing), over ``lists`` [n,nprobe] where given."""
        params = None if self.rows is None else (self._params[0] if self._params else self._search_params())
        if lists is None:
            d, ids = self.index.search(q, kk, params=params)
        else:  # FAISS's Python wrapper of search_preassigned takes no parameters: its C++ entry does
            import faiss

            q, lists = np.ascontiguousarray(q, np.float32), np.ascontiguousarray(lists, np.int64)
            d, ids = np.empty((len(q), kk), np.float32), np.empty((len(q), kk), np.int64)
            self.index.search_preassigned_c(len(q), faiss.swig_ptr(q), kk, faiss.swig_ptr(lists),
                                            faiss.swig_ptr(np.zeros(lists.shape, np.float32)), faiss.swig_ptr(d),
                                            faiss.swig_ptr(ids), False, params)
        return d, (ids if self.rows is None else np.where(ids >= 0, self.rows[np.maximum(ids, 0)], -1))

    def search(self, q: np.ndarray, k: int, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.kind in EXACT_TOP_KINDS:
            lists = self.probes(q) if self.kind == "ivf" else None
            return exact_top(q, z, k, lambda rows, kk: self._candidates(
                q[rows], kk, None if lists is None else lists[rows]), len(z))
        rerank = self.kind in RERANKED_KINDS
        kk = min(len(z), k * self.cfg.rerank_factor) if rerank else k
        if self.rows is None:  # no replacement since the last build: internal ids are bank rows
            d, i = self.index.search(q, kk)
        else:
            d, ids = self.index.search(q, kk, params=self._params[0] if self._params else self._search_params())
            i = np.where(ids >= 0, self.rows[np.maximum(ids, 0)], -1)
        if rerank:  # exact distances of the candidates, then the best k
            safe = np.maximum(i, 0)
            diff = z[safe] - q[:, None, :]
            d = np.where(i >= 0, np.einsum("bkd,bkd->bk", diff, diff), np.inf)
            order = np.argsort(d, axis=1, kind="stable")[:, :k]
            d, i = np.take_along_axis(d, order, 1), np.take_along_axis(i, order, 1)
        d = np.where(i < 0, np.inf, d)
        return np.maximum(d, 0.0), i

    def serialize(self) -> np.ndarray:
        import faiss

        return faiss.serialize_index(self.index)

    def mapping(self) -> np.ndarray:
        """Internal id -> bank row (-1: tombstone), for every id the index holds."""
        if self.rows is None:
            return np.arange(self.index.ntotal, dtype=np.int64)
        return self.rows[: self.index.ntotal].copy()

    def deserialize(self, blob: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Take a serialised index and its map (None: the identity)."""
        import faiss

        self._identity()
        self.index = faiss.deserialize_index(np.ascontiguousarray(blob, dtype=np.uint8))
        if rows is not None and not np.array_equal(rows, np.arange(len(rows))):
            self._set_map(rows)
        if self.kind in HNSW_KINDS:
            self.index.hnsw.efSearch = self.cfg.hnsw_ef_search
        elif self.kind in ("ivf", "ivf-pq"):
            self.index.nprobe = min(self.cfg.ivf_nprobe, self.index.nlist)


def make_index(dim: int, kind: str, cfg: IndexConfig) -> "ExactIndex | FaissIndex":
    """An empty index of backend ``kind`` (not ``auto``) over ``dim``-dimensional latents."""
    return ExactIndex(dim, cfg) if kind == "exact" else FaissIndex(dim, kind, cfg)


# -- ``auto`` retrieval: the cheapest index whose decisions are exact search's -----------------------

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
    import faiss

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
