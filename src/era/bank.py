"""The knowledge bank ``M = {(z_i, a_i, ρ_i)}`` with ``z_next`` and provenance (DESIGN §4.4–5).

Retrieval has FAISS's shape: ``search(z [B,D], k) -> (distances [B,k], indices [B,k])``,
batched, nearest first, distances **squared** L2 (as ``IndexFlatL2``), ``-1`` for a missing
neighbour. Interchangeable backends: ``exact`` (vectorised NumPy) and ``faiss-flat``
(``IndexFlatL2``) give the same neighbours; ``hnsw``, ``ivf``, ``ivf-pq`` and ``hnsw-sq8`` (8-bit
codes per dimension; both re-ranked exactly on the float32 latents) and ``sq-fp16`` (float16 codes)
trade recall for speed or memory and report ``recall@k``. Indexes
grow with the bank, entry by entry, and can be persisted beside it.

Replacing an entry (a bank at capacity) costs O(1) amortised for every backend: ``exact`` scans
the latents themselves; a FAISS index gets the new latent under a fresh internal id and a
tombstone on the old one (a bitmap the search skips through FAISS's ``IDSelectorBitmap``, and a
map internal id -> bank row), and is rebuilt once tombstones exceed
``IndexConfig.compact_tombstones`` of the live entries. An index file (version 2) stores that map,
so a bank with tombstones persists as it is; version 1 files (no map: the identity) still load.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .config import INDEX_KINDS, IndexConfig
from .errors import DataFormatError, InputError
from .io import content_hash, load_arrays, save_arrays

KIND = "knowledge-bank"
VERSION = 2
SOURCE_EXPERT, SOURCE_ONLINE = 0, 1
#: Online entries by label (issue #15): ERA's own action (code 1, the paper's ``online``, so old
#: banks load unchanged), the VPF teacher's at the visited state, the sensing-limited oracle's.
SOURCE_ONLINE_SELF, SOURCE_ONLINE_TEACHER, SOURCE_ONLINE_ORACLE = SOURCE_ONLINE, 2, 3
ONLINE_SOURCES = (SOURCE_ONLINE_SELF, SOURCE_ONLINE_TEACHER, SOURCE_ONLINE_ORACLE)
SOURCE_NAMES = {SOURCE_EXPERT: "expert", SOURCE_ONLINE_SELF: "online-self", SOURCE_ONLINE_TEACHER: "online-teacher",
                SOURCE_ONLINE_ORACLE: "online-oracle"}
BACKENDS = INDEX_KINDS
HNSW_KINDS = ("hnsw", "hnsw-sq8")
#: Indexes over compressed codes: their top ``k · rerank_factor`` candidates are re-ranked exactly.
RERANKED_KINDS = ("ivf-pq", "hnsw-sq8")
INDEX_KIND, INDEX_VERSION = "bank-index", 2  # 2: the map internal id -> bank row ("rows")
INDEX_VERSIONS = (1, 2)  # read: version 1 has no map (the identity)


def read_index_file(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """``(arrays, meta)`` of a persisted index, of any version this ERA reads (INDEX_VERSIONS)."""
    return load_arrays(path, INDEX_KIND, INDEX_VERSIONS)


def retrieval_weights(distances: np.ndarray, reliability: np.ndarray, tau: float) -> np.ndarray:
    """``softmax(−d²/τ + log ρ)`` over the last axis; ``distances`` are squared L2 (inf: missing)."""
    logits = -distances / tau + np.log(np.maximum(reliability, 1e-30))
    if np.isfinite(distances).all():  # the usual case: every neighbour present
        e = np.exp(logits - logits.max(axis=-1, keepdims=True))
        return e / e.sum(axis=-1, keepdims=True)
    logits = np.where(np.isfinite(distances), logits, -np.inf)
    top = logits.max(axis=-1, keepdims=True)
    e = np.exp(logits - np.where(np.isfinite(top), top, 0.0))
    total = e.sum(axis=-1, keepdims=True)
    return e / np.where(total > 0, total, 1.0)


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


class _Exact:
    """Brute force in one pass over the latents (FAISS's SIMD scan with a heap, or its BLAS
    path for large batches), then the candidates ordered by distance, ties by index."""

    #: extra candidates fetched so that ties at the k-th distance are still ordered by index
    TIE_MARGIN = 8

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

        kk = min(len(z), k + self.TIE_MARGIN)
        d, idx = faiss.knn(q, z, kk)
        order = np.lexsort((idx, d), axis=1)[:, :k]
        return np.maximum(np.take_along_axis(d, order, axis=1), 0.0), np.take_along_axis(idx, order, axis=1)


class _Faiss:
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

    def search(self, q: np.ndarray, k: int, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


@dataclass(frozen=True)
class Provenance:
    """Where an entry came from: its source (``SOURCE_NAMES``: expert, online-self / -teacher / -oracle), episode and step."""

    source: str
    episode: int
    step: int


class KnowledgeBank:
    """Entries with latent ``z``, residual action ``a``, reliability ``ρ``, successor ``z_next``
    and provenance. ``backend`` picks the retrieval implementation."""

    _FIELDS = ("z", "action", "reliability", "z_next", "source", "episode", "step", "inserted")

    def __init__(self, dim: int, backend: str = "exact", index: IndexConfig | None = None):
        if backend not in BACKENDS:
            raise InputError(f"backend: expected one of {BACKENDS}, got {backend!r}")
        self.dim, self.requested, self.index_config = int(dim), backend, index or IndexConfig()
        self.backend = "exact" if backend == "auto" else backend
        self._n = 0
        self._buf = {
            "z": np.zeros((0, dim), np.float32), "action": np.zeros((0, 3), np.float32),
            "reliability": np.zeros(0, np.float32), "z_next": np.zeros((0, dim), np.float32),
            "source": np.zeros(0, np.int8), "episode": np.zeros(0, np.int32), "step": np.zeros(0, np.int32),
            "inserted": np.zeros(0, np.int64),
        }
        self._clock = 0  # insertion counter: entry ages for FIFO replacement
        self._index = self._make_index(self.backend)
        #: ``auto``: the last measured choice (era.index_choice; cached in the index file) and its timings
        self.auto_choice: dict | None = None
        self.auto_measurement: dict | None = None

    def _make_index(self, kind: str):
        return _Exact(self.dim, self.index_config) if kind == "exact" else _Faiss(self.dim, kind, self.index_config)

    def _maybe_switch(self) -> None:
        """``auto``: from ``auto_threshold`` entries on, the index measured fastest at recall@5 ≥ 0.99
        (:func:`era.index_choice.choose_index`), measured again each time the bank has doubled."""
        if self.requested != "auto" or self._n < self.index_config.auto_threshold:
            return
        if self.auto_choice is not None and self._n < 2 * self.auto_choice["size"]:
            return
        from .index_choice import choose_index

        choice, index, self.auto_measurement = choose_index(self)
        self._adopt(choice, index)

    def _adopt(self, choice: dict, index=None) -> None:
        """Take an ``auto`` choice: its backend (and HNSW efSearch), with ``index`` already built
        on this bank's latents, or, for a FAISS backend without one, an empty index that
        :meth:`load_index` fills (a checkpoint's cached choice)."""
        self.auto_choice = dict(choice)
        self.backend = choice["backend"]
        if choice.get("setting"):  # the efSearch / nprobe that reached the recall
            self.index_config = replace(self.index_config, **{choice["setting"]: int(choice["value"])})
        self._index = index if index is not None else self._make_index(self.backend)

    # views of the live rows (growing the bank reallocates geometrically, not per entry)
    z = property(lambda self: self._buf["z"][: self._n])
    action = property(lambda self: self._buf["action"][: self._n])
    reliability = property(lambda self: self._buf["reliability"][: self._n])
    z_next = property(lambda self: self._buf["z_next"][: self._n])
    source = property(lambda self: self._buf["source"][: self._n])
    episode = property(lambda self: self._buf["episode"][: self._n])
    step = property(lambda self: self._buf["step"][: self._n])
    inserted = property(lambda self: self._buf["inserted"][: self._n])

    def __len__(self) -> int:
        return self._n

    @property
    def tombstones(self) -> int:
        """Replaced entries whose old latent a FAISS index still holds (0 for exact search)."""
        return getattr(self._index, "dead", 0)

    @property
    def payload_bytes(self) -> int:
        """Bytes of the arrays retrieval needs: latents, actions, reliability."""
        return self.z.nbytes + self.action.nbytes + self.reliability.nbytes

    def reserve(self, n: int) -> None:
        """Room for ``n`` entries in one allocation (a bank about to take many ``add`` calls:
        geometric growth would otherwise hold the old and the new buffers at once)."""
        self._reserve(int(n))

    def reindex(self, backend: str, index: IndexConfig | None = None) -> "KnowledgeBank":
        """This bank behind another retrieval backend, in place: the entries stay where they are
        and only the index is built again (``with_backend`` copies them)."""
        if backend not in BACKENDS or backend == "auto":
            raise InputError(f"backend: expected one of {tuple(b for b in BACKENDS if b != 'auto')}, got {backend!r}")
        self.requested = self.backend = backend
        self.index_config = index or self.index_config
        self.auto_choice = self.auto_measurement = None
        self._index = self._make_index(backend)
        self._index.reset(self.z)
        self.check_recall()
        return self

    def _reserve(self, n: int) -> None:
        cap = len(self._buf["z"])
        if n <= cap:
            return
        new_cap = max(n, int(cap * 1.5) + 64)
        for name, old in self._buf.items():
            grown = np.zeros((new_cap, *old.shape[1:]), old.dtype)
            grown[: self._n] = old[: self._n]
            self._buf[name] = grown

    def _check_rows(self, z, action, z_next, reliability) -> tuple[np.ndarray, ...]:
        z = self._matrix("z", z)
        n = len(z)
        action = np.asarray(action, np.float32)
        if action.shape != (n, 3) or not np.isfinite(action).all():
            raise InputError(f"action: expected finite [{n}, 3], got shape {action.shape}")
        z_next = self._matrix("z_next", z_next)
        if len(z_next) != n:
            raise InputError(f"z_next: expected {n} rows, got {len(z_next)}")
        rel = np.broadcast_to(np.asarray(reliability, np.float32), (n,))
        if not (np.isfinite(rel).all() and np.all(rel > 0)):
            raise InputError("reliability: expected finite values > 0")
        return z, action, z_next, rel

    def add(self, z: np.ndarray, action: np.ndarray, z_next: np.ndarray, source: int | np.ndarray,
            episode: np.ndarray | int = -1, step: np.ndarray | int = -1,
            reliability: np.ndarray | float = 1.0) -> np.ndarray:
        """Append entries (reliability 1.0 unless given); returns their indices."""
        z, action, z_next, rel = self._check_rows(z, action, z_next, reliability)
        n, start = len(z), self._n
        self._reserve(start + n)
        rows = slice(start, start + n)
        b = self._buf
        b["z"][rows], b["action"][rows], b["z_next"][rows], b["reliability"][rows] = z, action, z_next, rel
        b["source"][rows] = np.broadcast_to(np.asarray(source, np.int8), (n,))
        b["episode"][rows] = np.broadcast_to(np.asarray(episode, np.int32), (n,))
        b["step"][rows] = np.broadcast_to(np.asarray(step, np.int32), (n,))
        b["inserted"][rows] = self._clock + np.arange(n)
        self._clock += n
        self._n = start + n
        self._index.add(z)
        self._maybe_switch()
        return np.arange(start, start + n)

    def replace(self, i: int, z: np.ndarray, action: np.ndarray, z_next: np.ndarray, source: int,
                episode: int = -1, step: int = -1, reliability: float = 1.0) -> None:
        """Overwrite entry ``i`` (capacity-bounded growth); O(1) amortised for every backend."""
        if not 0 <= i < self._n:
            raise InputError(f"index {i} out of range for a bank of {self._n}")
        z, action, z_next, rel = self._check_rows(np.reshape(z, (1, -1)), np.reshape(action, (1, 3)),
                                                  np.reshape(z_next, (1, -1)), reliability)
        b = self._buf
        b["z"][i], b["action"][i], b["z_next"][i], b["reliability"][i] = z[0], action[0], z_next[0], rel[0]
        b["source"][i], b["episode"][i], b["step"][i] = source, episode, step
        b["inserted"][i] = self._clock
        self._clock += 1
        self._index.replace(i, z, self.z)  # O(1) amortised: a tombstone, rarely a rebuild

    def _matrix(self, name: str, x: np.ndarray) -> np.ndarray:
        a = np.ascontiguousarray(x, dtype=np.float32)
        if a.ndim != 2 or a.shape[1] != self.dim:
            raise InputError(f"{name}: expected shape [n, {self.dim}], got {list(a.shape)}")
        if not np.isfinite(a).all():
            raise InputError(f"{name}: contains NaN or inf")
        return a

    def search(self, z: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest entries of each query.

        Args:
            z: [B, dim] query latents.
            k: neighbours per query, ``1 <= k <= len(self)``.

        Returns:
            distances [B,k] float32 squared L2 (inf where missing), indices [B,k] int64 (-1 where missing).
        """
        q = self._matrix("query", z)
        if len(self) == 0:
            raise InputError("search: the knowledge bank is empty")
        if not (isinstance(k, (int, np.integer)) and 1 <= k <= len(self)):
            raise InputError(f"k: expected an integer in [1, {len(self)}] (the bank size), got {k!r}")
        d, i = self._index.search(q, int(k), self.z)
        return d.astype(np.float32), i.astype(np.int64)

    def downweight(self, indices: np.ndarray, factor: float, floor: float = 1e-3) -> None:
        """Multiply the reliability of ``indices`` by ``factor`` (repeats compound), floored at ``floor``."""
        idx = np.asarray(indices, dtype=np.int64).ravel()
        idx = idx[idx >= 0]
        if idx.size and (idx.max() >= len(self)):
            raise InputError(f"indices: {idx.max()} out of range for a bank of {len(self)}")
        if not (0 < factor <= 1) or not (0 < floor <= 1):
            raise InputError(f"factor and floor: expected values in (0, 1], got {factor}, {floor}")
        rel = self._buf["reliability"]
        np.multiply.at(rel, idx, np.float32(factor))
        rel[idx] = np.maximum(rel[idx], np.float32(floor))

    def eviction_candidate(self, rule: str) -> int:
        """The entry a full bank gives up: ``fifo`` the oldest; ``least-reliable`` the lowest ρ,
        the oldest among equals."""
        if rule == "fifo":
            return int(np.argmin(self.inserted))
        if rule == "least-reliable":
            return int(np.lexsort((self.inserted, self.reliability))[0])
        raise InputError(f"replacement: expected 'fifo' or 'least-reliable', got {rule!r}")

    def provenance(self, i: int) -> Provenance:
        return Provenance(SOURCE_NAMES.get(int(self.source[i]), "unknown"), int(self.episode[i]), int(self.step[i]))

    def with_backend(self, backend: str, index: IndexConfig | None = None) -> "KnowledgeBank":
        """The same entries behind another retrieval backend (and index settings)."""
        other = KnowledgeBank(self.dim, backend, index or self.index_config)
        other.add(self.z, self.action, self.z_next, self.source, self.episode, self.step, self.reliability)
        other._buf["inserted"][: len(self)] = self.inserted
        other._clock = self._clock
        other.check_recall()
        return other

    def recall(self, queries: np.ndarray, k: int = 5) -> float:
        """recall@k of this bank's index against exact search on ``queries`` (:func:`recall_at_k`)."""
        q = self._matrix("query", queries)
        _, found = self.search(q, k)
        return recall_at_k(found, q, self.z, _Exact(self.dim, self.index_config).search(q, k, self.z)[0])

    def check_recall(self, seed: int = 0) -> float | None:
        """Enforce ``index_config.recall_floor`` on the current index (see IndexConfig)."""
        floor = self.index_config.recall_floor
        if floor is None or isinstance(self._index, _Exact) or len(self) < 2:
            return None
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(self), min(256, len(self)), replace=False)
        q = self.z[pick] + rng.normal(0.0, 1e-3, (len(pick), self.dim)).astype(np.float32)
        r = self.recall(q, min(5, len(self)))
        if r < floor:
            if not self.index_config.fallback_to_exact:
                raise InputError(f"index {self.backend!r}: recall@5 {r:.3f} is below the floor {floor}; "
                                 "tune the index or allow fallback_to_exact")
            self.backend, self._index = "exact", _Exact(self.dim, self.index_config)
        return r

    def save_index(self, path: str | os.PathLike) -> Path | None:
        """Persist a FAISS index with its map internal id -> bank row (tombstones included, so
        no rebuild) and what it indexes (size, dimension, hash of the latents)."""
        meta = {"backend": self.backend, "size": len(self), "dim": self.dim, "z_sha256": content_hash({"z": self.z})}
        if self.auto_choice is not None:  # valid until the bank doubles (as in flight): loading does not measure
            meta["auto"] = self.auto_choice
        if isinstance(self._index, _Exact):  # only an auto choice to cache
            if "auto" not in meta:
                return None
            return save_arrays(path, INDEX_KIND, INDEX_VERSION, {"index": np.zeros(0, np.uint8),
                                                                 "rows": np.zeros(0, np.int64)}, {**meta, "tombstones": 0})
        ix = self._index
        return save_arrays(path, INDEX_KIND, INDEX_VERSION, {"index": ix.serialize(), "rows": ix.mapping()},
                           {**meta, "tombstones": ix.dead})

    def load_index(self, path: str | os.PathLike) -> None:
        """Use a persisted index instead of rebuilding it; refuses one that does not match this bank."""
        arrays, meta = read_index_file(path)
        if meta.get("backend") != self.backend:
            raise DataFormatError(f"{path}: a {meta.get('backend')!r} index, this bank uses {self.backend!r}")
        if meta.get("size") != len(self) or meta.get("dim") != self.dim:
            raise DataFormatError(f"{path}: index of {meta.get('size')} x {meta.get('dim')}, bank is {len(self)} x {self.dim}")
        if meta.get("z_sha256") != content_hash({"z": self.z}):
            raise DataFormatError(f"{path}: the index was built on other latents than this bank's")
        if self.backend == "exact":  # an auto choice of exact search: nothing to load
            return
        rows = arrays.get("rows")  # absent in version 1: the identity
        if rows is not None:
            rows = np.asarray(rows)
            ok = rows.ndim == 1 and rows.dtype.kind in "iu"
            rows = rows.astype(np.int64) if ok else rows
            live = rows[rows >= 0] if ok else rows
            if not (ok and rows.min(initial=-1) >= -1 and len(live) == len(self)
                    and np.array_equal(np.bincount(live, minlength=len(self)), np.ones(len(self), np.int64))):
                raise DataFormatError(f"{path}: the index's map to bank rows is not one id per row of {len(self)}")
        index = self._make_index(self.backend)
        try:
            index.deserialize(arrays["index"], rows)
        except Exception as exc:  # faiss raises RuntimeError on a corrupt blob
            raise DataFormatError(f"{path}: corrupt index ({exc})") from None
        held = len(self) if rows is None else len(rows)
        if index.index.ntotal != held or index.index.d != self.dim:
            raise DataFormatError(f"{path}: index holds {index.index.ntotal} x {index.index.d}, expected {held} x {self.dim}")
        self._index = index

    # -- persistence ---------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> Path:
        arrays = {name: getattr(self, name) for name in self._FIELDS}
        return save_arrays(path, KIND, VERSION, arrays, {"dim": self.dim, "size": len(self), "clock": self._clock})

    @classmethod
    def load(cls, path: str | os.PathLike, backend: str = "exact", dim: int | None = None,
             index: IndexConfig | None = None, auto_choice: dict | None = None) -> "KnowledgeBank":
        """Read a bank file. ``auto_choice``: an ``auto`` bank's cached choice (from its index file),
        taken without measuring while the bank has not doubled since it was measured (the rule in
        flight); a FAISS one must then be filled by :meth:`load_index`."""
        arrays, meta = load_arrays(path, KIND, VERSION)
        stored = int(meta.get("dim", -1))
        if dim is not None and stored != dim:
            raise DataFormatError(f"{path}: bank latent dimension {stored}, expected {dim}")
        bank = cls(stored, backend, index)
        size = int(meta.get("size", -1))
        cached = (backend == "auto" and auto_choice is not None and isinstance(auto_choice.get("size"), int)
                  and auto_choice["size"] <= size < 2 * auto_choice["size"])
        if cached:
            bank.auto_choice = dict(auto_choice)  # no measurement until the bank has doubled since it
        try:
            bank.add(arrays["z"], arrays["action"], arrays["z_next"], arrays["source"], arrays["episode"],
                     arrays["step"], arrays["reliability"])
            bank._buf["inserted"][: len(bank)] = arrays["inserted"]
            bank._clock = int(meta.get("clock", len(bank)))
            if cached:
                bank._adopt(auto_choice)
            if bank.backend == "exact" or not cached:  # a cached FAISS index is checked once loaded
                bank.check_recall()
        except (KeyError, InputError, ValueError) as exc:
            raise DataFormatError(f"{path}: malformed knowledge bank ({exc})") from None
        return bank
