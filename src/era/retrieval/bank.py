"""The knowledge bank ``M = {(z_i, a_i, ρ_i)}`` with ``z_next`` and provenance.

Retrieval has FAISS's shape: ``search(z [B,D], k) -> (distances [B,k], indices [B,k])``,
batched, nearest first, distances **squared** L2 (as ``IndexFlatL2``), ``-1`` for a missing
neighbour. This module holds the entries (storage with geometric growth, validation, reliability,
replacement, provenance); the backends that search them are :mod:`era.retrieval.index` (``exact``:
brute force with ``faiss.knn``), ``auto``'s choice among them :mod:`era.retrieval.index`, the
bank and index files :mod:`era.retrieval.bank`.

The knowledge bank's files: the bank itself (kind ``knowledge-bank``) and its index beside it (``bank-index``).

A bank file holds the entry columns (``FIELDS``) and ``dim``, ``size`` and ``clock`` (the insertion
counter); version 2 files have no ``span`` column (every entry one step) and still load. An index
file holds a serialised FAISS index, its map internal id -> bank row (version 2, tombstones
included, so a bank with replaced entries persists as it is; version 1 files have no map:
the identity, and still load), and what it indexes (backend, size, dimension, hash of the latents),
with an ``auto`` bank's cached choice (:func:`era.retrieval.index.choose_index`).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from era.artifacts.io import content_hash, load_arrays, save_arrays
from era.errors import DataFormatError, InputError
from era.retrieval.config import INDEX_KINDS, IndexConfig
from era.retrieval.index import ExactIndex, FaissIndex, choose_index, exact_recall, holds, make_index, probe_queries

SOURCE_EXPERT, SOURCE_ONLINE = 0, 1
#: Online entries by label: ERA's own action (code 1, the paper's ``online``, so old
#: banks load unchanged), the VPF teacher's at the visited state, the sensing-limited oracle's.
SOURCE_ONLINE_SELF, SOURCE_ONLINE_TEACHER, SOURCE_ONLINE_ORACLE = SOURCE_ONLINE, 2, 3
#: Corrections: a verified decision whose proposal another retrieved candidate (``verified``) or the
#: wide search (``searched``) replaced, stored with the residual of the command that flew.
SOURCE_VERIFIED, SOURCE_SEARCHED = 4, 5
ONLINE_SOURCES = (SOURCE_ONLINE_SELF, SOURCE_ONLINE_TEACHER, SOURCE_ONLINE_ORACLE, SOURCE_VERIFIED, SOURCE_SEARCHED)
SOURCE_NAMES = {SOURCE_EXPERT: "expert", SOURCE_ONLINE_SELF: "online-self", SOURCE_ONLINE_TEACHER: "online-teacher",
                SOURCE_ONLINE_ORACLE: "online-oracle", SOURCE_VERIFIED: "verified", SOURCE_SEARCHED: "searched"}


@dataclass(frozen=True)
class Provenance:
    """Where an entry came from: its source (``SOURCE_NAMES``: expert, online-self / -teacher / -oracle,
    verified, searched), episode and step, and the ``span`` of consecutive steps it stands for from
    ``step`` on (a condensed entry, :mod:`era.retrieval.condense`; 1 otherwise)."""

    source: str
    episode: int
    step: int
    span: int = 1

    @property
    def steps(self) -> range:
        """The episode's steps this entry stands for."""
        return range(self.step, self.step + self.span)


class KnowledgeBank:
    """Entries with latent ``z``, residual action ``a``, reliability ``ρ``, successor ``z_next``
    and provenance. ``backend`` picks the retrieval implementation."""

    def __init__(self, dim: int, backend: str = "exact", index: IndexConfig | None = None):
        if backend not in INDEX_KINDS:
            raise InputError(f"backend: expected one of {INDEX_KINDS}, got {backend!r}")
        self.dim, self.requested, self.index_config = int(dim), backend, index or IndexConfig()
        self.backend = "exact" if backend == "auto" else backend
        self._n = 0
        self._buf = {
            "z": np.zeros((0, dim), np.float32), "action": np.zeros((0, 3), np.float32),
            "reliability": np.zeros(0, np.float32), "z_next": np.zeros((0, dim), np.float32),
            "source": np.zeros(0, np.int8), "episode": np.zeros(0, np.int32), "step": np.zeros(0, np.int32),
            "span": np.zeros(0, np.int32), "inserted": np.zeros(0, np.int64),
        }
        self._clock = 0  # insertion counter: entry ages for FIFO replacement
        #: bumped by every change of the entries' latents (``add``, ``replace``): what a prepared copy of the
        #: search structure (:mod:`era.retrieval.compiled`) checks before it flies
        self.generation = 0
        self._index = make_index(self.dim, self.backend, self.index_config)
        #: ``auto``: the last measured choice (era.retrieval.index; cached in the index file) and its timings
        self.auto_choice: dict | None = None
        self.auto_measurement: dict | None = None
        #: ``auto``: what a candidate index is judged by: ``match(index)``, the share of a probe's
        #: decisions it leaves unchanged (:func:`era.retrieval.index_match.decision_match`, set by
        #: ``era pretrain`` and by refinement on the checkpoint it grows); None: recall@5 against exact search
        self.match = None

    def _maybe_switch(self) -> None:
        """``auto``: from ``auto_threshold`` entries on, the cheapest index whose decisions are exact
        search's (:func:`era.retrieval.index.choose_index`), chosen again each time the bank has doubled."""
        if self.requested != "auto" or self._n < self.index_config.auto_threshold:
            return
        if holds(self.auto_choice, self._n):  # not yet doubled since it was measured
            return
        self.rechoose()

    def rechoose(self) -> dict | None:
        """``auto``: measure the index choice now (at any size from ``auto_threshold`` on) and take it;
        returns the choice (None: not an ``auto`` bank, or below the threshold)."""
        if self.requested != "auto" or self._n < self.index_config.auto_threshold:
            return None
        choice, index, self.auto_measurement = choose_index(self, self.match)
        self._adopt(choice, index)
        return choice

    def choose_auto(self, match) -> dict | None:
        """Make this an ``auto`` bank judged by ``match`` (see :attr:`match`) and measure its choice now."""
        self.requested, self.match = "auto", match
        return self.rechoose()

    @contextlib.contextmanager
    def using(self, index) -> Iterator[None]:
        """Search through ``index`` (built on this bank's latents) inside the block: what a candidate
        index would make of the decisions."""
        kept = self._index
        self._index = index
        try:
            yield
        finally:
            self._index = kept

    def _adopt(self, choice: dict, index=None) -> None:
        """Take an ``auto`` choice: its backend (and HNSW efSearch), with ``index`` already built
        on this bank's latents, or, for a FAISS backend without one, an empty index that
        :meth:`load_index` fills (a checkpoint's cached choice)."""
        self.auto_choice = dict(choice)
        self.backend = choice["backend"]
        if choice.get("setting"):  # the efSearch / nprobe that reached the recall
            self.index_config = replace(self.index_config, **{choice["setting"]: int(choice["value"])})
        self._index = index if index is not None else make_index(self.dim, self.backend, self.index_config)

    # views of the live rows (growing the bank reallocates geometrically, not per entry)
    z = property(lambda self: self._buf["z"][: self._n])
    action = property(lambda self: self._buf["action"][: self._n])
    reliability = property(lambda self: self._buf["reliability"][: self._n])
    z_next = property(lambda self: self._buf["z_next"][: self._n])
    source = property(lambda self: self._buf["source"][: self._n])
    episode = property(lambda self: self._buf["episode"][: self._n])
    step = property(lambda self: self._buf["step"][: self._n])
    span = property(lambda self: self._buf["span"][: self._n])
    inserted = property(lambda self: self._buf["inserted"][: self._n])

    def __len__(self) -> int:
        return self._n

    @property
    def search_index(self) -> ExactIndex | FaissIndex:
        """The index that searches now (the one :meth:`using` put in place, inside its block)."""
        return self._index

    @property
    def tombstones(self) -> int:
        """Replaced entries whose old latent a FAISS index still holds (0 for exact search)."""
        return getattr(self._index, "dead", 0)

    @property
    def payload_bytes(self) -> int:
        """Bytes of the arrays retrieval needs: latents, actions, reliability."""
        return self.z.nbytes + self.action.nbytes + self.reliability.nbytes

    def reindex(self, backend: str, index: IndexConfig | None = None) -> "KnowledgeBank":
        """This bank behind another retrieval backend, in place: the entries stay where they are
        and only the index is built again (``with_backend`` copies them)."""
        if backend not in INDEX_KINDS or backend == "auto":
            raise InputError(f"backend: expected one of {tuple(b for b in INDEX_KINDS if b != 'auto')}, got {backend!r}")
        self.requested = self.backend = backend
        self.index_config = index or self.index_config
        self.auto_choice = self.auto_measurement = None
        self._index = make_index(self.dim, backend, self.index_config)
        self._index.reset(self.z)
        self.check_recall()
        return self

    def reserve(self, n: int) -> None:
        """Room for ``n`` entries in one allocation (a bank about to take many ``add`` calls:
        geometric growth would otherwise hold the old and the new buffers at once)."""
        n, cap = int(n), len(self._buf["z"])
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
            reliability: np.ndarray | float = 1.0, span: np.ndarray | int = 1) -> np.ndarray:
        """Append entries (reliability 1.0 and one step each unless given); returns their indices."""
        z, action, z_next, rel = self._check_rows(z, action, z_next, reliability)
        span = np.broadcast_to(np.asarray(span, np.int32), (len(z),))
        if span.size and span.min() < 1:
            raise InputError(f"span: expected integers >= 1, got {int(span.min())}")
        n, start = len(z), self._n
        self.reserve(start + n)
        rows = slice(start, start + n)
        b = self._buf
        b["z"][rows], b["action"][rows], b["z_next"][rows], b["reliability"][rows] = z, action, z_next, rel
        b["source"][rows] = np.broadcast_to(np.asarray(source, np.int8), (n,))
        b["episode"][rows] = np.broadcast_to(np.asarray(episode, np.int32), (n,))
        b["step"][rows] = np.broadcast_to(np.asarray(step, np.int32), (n,))
        b["span"][rows] = span
        b["inserted"][rows] = self._clock + np.arange(n)
        self._clock += n
        self._n = start + n
        self.generation += 1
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
        b["source"][i], b["episode"][i], b["step"][i], b["span"][i] = source, episode, step, 1
        b["inserted"][i] = self._clock
        self._clock += 1
        self.generation += 1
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
        return Provenance(SOURCE_NAMES.get(int(self.source[i]), "unknown"), int(self.episode[i]), int(self.step[i]),
                          int(self.span[i]))

    def with_backend(self, backend: str, index: IndexConfig | None = None) -> "KnowledgeBank":
        """The same entries behind another retrieval backend (and index settings)."""
        other = KnowledgeBank(self.dim, backend, index or self.index_config)
        other.add(self.z, self.action, self.z_next, self.source, self.episode, self.step, self.reliability, self.span)
        other._buf["inserted"][: len(self)] = self.inserted
        other._clock = self._clock
        other.check_recall()
        return other

    def recall(self, queries: np.ndarray, k: int = 5) -> float:
        """recall@k of this bank's index against exact search on ``queries`` (:func:`era.retrieval.index.recall_at_k`)."""
        q = self._matrix("query", queries)
        return exact_recall(self.search(q, k)[1], q, self.z, self.index_config)

    def check_recall(self, seed: int = 0) -> float | None:
        """Enforce ``index_config.recall_floor`` on the current index (see IndexConfig)."""
        floor = self.index_config.recall_floor
        if floor is None or isinstance(self._index, ExactIndex) or len(self) < 2:
            return None
        r = self.recall(probe_queries(self.z, seed), min(5, len(self)))
        if r < floor:
            if not self.index_config.fallback_to_exact:
                raise InputError(f"index {self.backend!r}: recall@5 {r:.3f} is below the floor {floor}; "
                                 "tune the index or allow fallback_to_exact")
            self.backend, self._index = "exact", ExactIndex(self.dim, self.index_config)
        return r

    # -- persistence (era.retrieval.bank) -----------------------------------------------------

    def save_index(self, path: str | os.PathLike) -> Path | None:
        """Persist a FAISS index with its map internal id -> bank row (tombstones included, so
        no rebuild) and what it indexes (size, dimension, hash of the latents)."""
        return save_index(path, self._index, self.backend, self.z, self.auto_choice)

    def load_index(self, path: str | os.PathLike) -> None:
        """Use a persisted index instead of rebuilding it; refuses one that does not match this bank."""
        index = load_index(path, self.backend, self.z, self.index_config)
        if index is not None:
            self._index = index

    def save(self, path: str | os.PathLike) -> Path:
        return save_bank(path, {name: getattr(self, name) for name in FIELDS}, self.dim, self._clock)

    @classmethod
    def load(cls, path: str | os.PathLike, backend: str = "exact", dim: int | None = None,
             index: IndexConfig | None = None, auto_choice: dict | None = None) -> "KnowledgeBank":
        """Read a bank file. ``auto_choice``: an ``auto`` bank's cached choice (from its index file),
        taken without measuring while the bank has not doubled since it was measured (the rule in
        flight); a FAISS one must then be filled by :meth:`load_index`."""
        arrays, meta = read_bank(path, dim)
        bank = cls(int(meta.get("dim", -1)), backend, index)
        cached = backend == "auto" and holds(auto_choice, int(meta.get("size", -1)))
        if cached:
            bank.auto_choice = dict(auto_choice)  # no measurement until the bank has doubled since it
        try:
            bank.add(arrays["z"], arrays["action"], arrays["z_next"], arrays["source"], arrays["episode"],
                     arrays["step"], arrays["reliability"], arrays["span"])
            bank._buf["inserted"][: len(bank)] = arrays["inserted"]
            bank._clock = int(meta.get("clock", len(bank)))
            if cached:
                bank._adopt(auto_choice)
            if bank.backend == "exact" or not cached:  # a cached FAISS index is checked once loaded
                bank.check_recall()
        except (KeyError, InputError, ValueError) as exc:
            raise DataFormatError(f"{path}: malformed knowledge bank ({exc})") from None
        return bank


# -- The knowledge bank's files: the bank itself (kind ``knowledge-bank``) and its index beside it (``bank-index``) ---

KIND = "knowledge-bank"
VERSION = 3  # 3: the ``span`` column (a condensed entry's run of steps)
VERSIONS = (2, 3)
#: The entry columns a bank file stores.
FIELDS = ("z", "action", "reliability", "z_next", "source", "episode", "step", "span", "inserted")
INDEX_KIND, INDEX_VERSION = "bank-index", 2  # 2: the map internal id -> bank row ("rows")
INDEX_VERSIONS = (1, 2)  # read: version 1 has no map (the identity)


def save_bank(path: str | os.PathLike, arrays: dict[str, np.ndarray], dim: int, clock: int) -> Path:
    """Write a bank's columns ``arrays`` (``FIELDS``) with its latent dimension and insertion clock."""
    return save_arrays(path, KIND, VERSION, arrays, {"dim": dim, "size": len(arrays["z"]), "clock": clock})


def read_bank(path: str | os.PathLike, dim: int | None = None) -> tuple[dict[str, np.ndarray], dict]:
    """``(arrays, meta)`` of a bank file; refuses one whose latent dimension is not ``dim`` (None: any)."""
    arrays, meta = load_arrays(path, KIND, VERSIONS)
    if "span" not in arrays and "z" in arrays:  # version 2: one step per entry
        arrays["span"] = np.ones(len(arrays["z"]), np.int32)
    stored = int(meta.get("dim", -1))
    if dim is not None and stored != dim:
        raise DataFormatError(f"{path}: bank latent dimension {stored}, expected {dim}")
    return arrays, meta


def read_index_file(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """``(arrays, meta)`` of a persisted index, of any version this ERA reads (INDEX_VERSIONS)."""
    return load_arrays(path, INDEX_KIND, INDEX_VERSIONS)


def save_index(path: str | os.PathLike, index: ExactIndex | FaissIndex, backend: str, z: np.ndarray,
               auto_choice: dict | None) -> Path | None:
    """Persist a FAISS index with its map internal id -> bank row and what it indexes (the bank's
    latents ``z``); exact search writes a file only to cache an ``auto`` choice (None otherwise)."""
    meta = {"backend": backend, "size": len(z), "dim": index.dim, "z_sha256": content_hash({"z": z})}
    if auto_choice is not None:  # valid until the bank doubles (as in flight): loading does not measure
        meta["auto"] = auto_choice
    if isinstance(index, ExactIndex):  # only an auto choice to cache
        if "auto" not in meta:
            return None
        return save_arrays(path, INDEX_KIND, INDEX_VERSION, {"index": np.zeros(0, np.uint8),
                                                             "rows": np.zeros(0, np.int64)}, {**meta, "tombstones": 0})
    return save_arrays(path, INDEX_KIND, INDEX_VERSION, {"index": index.serialize(), "rows": index.mapping()},
                       {**meta, "tombstones": index.dead})


def load_index(path: str | os.PathLike, backend: str, z: np.ndarray, cfg: IndexConfig) -> FaissIndex | None:
    """The persisted index of a bank with latents ``z`` [N,D] behind ``backend`` (None for exact
    search: nothing to load); refuses a file that does not match the bank."""
    arrays, meta = read_index_file(path)
    n, dim = z.shape
    if meta.get("backend") != backend:
        raise DataFormatError(f"{path}: a {meta.get('backend')!r} index, this bank uses {backend!r}")
    if meta.get("size") != n or meta.get("dim") != dim:
        raise DataFormatError(f"{path}: index of {meta.get('size')} x {meta.get('dim')}, bank is {n} x {dim}")
    if meta.get("z_sha256") != content_hash({"z": z}):
        raise DataFormatError(f"{path}: the index was built on other latents than this bank's")
    if backend == "exact":  # an auto choice of exact search: nothing to load
        return None
    rows = arrays.get("rows")  # absent in version 1: the identity
    if rows is not None:
        rows = np.asarray(rows)
        ok = rows.ndim == 1 and rows.dtype.kind in "iu"
        rows = rows.astype(np.int64) if ok else rows
        live = rows[rows >= 0] if ok else rows
        if not (ok and rows.min(initial=-1) >= -1 and len(live) == n
                and np.array_equal(np.bincount(live, minlength=n), np.ones(n, np.int64))):
            raise DataFormatError(f"{path}: the index's map to bank rows is not one id per row of {n}")
    index = FaissIndex(dim, backend, cfg)
    try:
        index.deserialize(arrays["index"], rows)
    except Exception as exc:  # faiss raises RuntimeError on a corrupt blob
        raise DataFormatError(f"{path}: corrupt index ({exc})") from None
    held = n if rows is None else len(rows)
    if index.index.ntotal != held or index.index.d != dim:
        raise DataFormatError(f"{path}: index holds {index.index.ntotal} x {index.index.d}, expected {held} x {dim}")
    return index
