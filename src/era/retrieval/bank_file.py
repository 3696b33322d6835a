"""The knowledge bank's files: the bank itself (kind ``knowledge-bank``) and its index beside it (``bank-index``).

A bank file holds the entry columns (``FIELDS``) and ``dim``, ``size`` and ``clock`` (the insertion
counter); version 2 files have no ``span`` column (every entry one step) and still load. An index
file holds a serialised FAISS index, its map internal id -> bank row (version 2, tombstones included, so a bank with replaced entries persists as it is; version 1 files have no map:
the identity, and still load), and what it indexes (backend, size, dimension, hash of the latents),
with an ``auto`` bank's cached choice (:mod:`era.retrieval.index_choice`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from era.artifacts.io import content_hash, load_arrays, save_arrays
from era.errors import DataFormatError
from era.retrieval.config import IndexConfig
from era.retrieval.index import ExactIndex, FaissIndex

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
