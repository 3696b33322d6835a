"""The knowledge bank ``M = {(z_i, a_i, ρ_i)}`` with ``z_next`` and provenance (DESIGN §4.4–5).

Retrieval has FAISS's shape: ``search(z [B,D], k) -> (distances [B,k], indices [B,k])``,
batched, nearest first, distances **squared** L2 (as ``IndexFlatL2``), ``-1`` for a missing
neighbour. Two interchangeable backends give the same neighbours: ``exact`` (vectorised NumPy)
and ``faiss-flat`` (``faiss.IndexFlatL2``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .io import load_arrays, save_arrays

KIND = "knowledge-bank"
VERSION = 1
SOURCE_EXPERT, SOURCE_ONLINE = 0, 1
SOURCE_NAMES = {SOURCE_EXPERT: "expert", SOURCE_ONLINE: "online"}
BACKENDS = ("exact", "faiss-flat")


def retrieval_weights(distances: np.ndarray, reliability: np.ndarray, tau: float) -> np.ndarray:
    """``softmax(−d²/τ + log ρ)`` over the last axis; ``distances`` are squared L2 (inf: missing)."""
    logits = -distances / tau + np.log(np.maximum(reliability, 1e-30))
    logits = np.where(np.isfinite(distances), logits, -np.inf)
    top = logits.max(axis=-1, keepdims=True)
    e = np.exp(logits - np.where(np.isfinite(top), top, 0.0))
    total = e.sum(axis=-1, keepdims=True)
    return e / np.where(total > 0, total, 1.0)


class _Exact:
    """Brute force: ``‖q‖² − 2 q·z + ‖z‖²`` as one matrix product, then a partial sort."""

    def __init__(self, dim: int):
        self.dim = dim

    def reset(self, z: np.ndarray) -> None:
        pass

    def add(self, z_new: np.ndarray) -> None:
        pass

    def search(self, q: np.ndarray, k: int, z: np.ndarray, sq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = sq[None, :] - 2.0 * (q @ z.T) + np.einsum("bd,bd->b", q, q)[:, None]
        n = d.shape[1]
        idx = np.argpartition(d, k - 1, axis=1)[:, :k] if k < n else np.tile(np.arange(n), (len(q), 1))
        part = np.take_along_axis(d, idx, axis=1)
        order = np.lexsort((idx, part), axis=1)  # by distance, ties by index
        idx = np.take_along_axis(idx, order, axis=1)
        return np.maximum(np.take_along_axis(part, order, axis=1), 0.0), idx


class _FaissFlat:
    def __init__(self, dim: int):
        import faiss

        self.index = faiss.IndexFlatL2(dim)

    def reset(self, z: np.ndarray) -> None:
        self.index.reset()
        self.index.add(z)

    def add(self, z_new: np.ndarray) -> None:
        self.index.add(z_new)

    def search(self, q: np.ndarray, k: int, z: np.ndarray, sq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d, i = self.index.search(q, k)
        d = np.where(i < 0, np.inf, d)
        return np.maximum(d, 0.0), i


@dataclass(frozen=True)
class Provenance:
    """Where an entry came from: its source (expert / online), episode and step."""

    source: str
    episode: int
    step: int


class KnowledgeBank:
    """Entries with latent ``z``, residual action ``a``, reliability ``ρ``, successor ``z_next``
    and provenance. ``backend`` picks the retrieval implementation."""

    _FIELDS = ("z", "action", "reliability", "z_next", "source", "episode", "step")

    def __init__(self, dim: int, backend: str = "exact"):
        if backend not in BACKENDS:
            raise InputError(f"backend: expected one of {BACKENDS}, got {backend!r}")
        self.dim, self.backend = int(dim), backend
        self._n = 0
        self._buf = {
            "z": np.zeros((0, dim), np.float32), "action": np.zeros((0, 3), np.float32),
            "reliability": np.zeros(0, np.float32), "z_next": np.zeros((0, dim), np.float32),
            "source": np.zeros(0, np.int8), "episode": np.zeros(0, np.int32), "step": np.zeros(0, np.int32),
            "sq": np.zeros(0, np.float32),
        }
        self._index = _Exact(dim) if backend == "exact" else _FaissFlat(dim)

    # views of the live rows (growing the bank reallocates geometrically, not per entry)
    z = property(lambda self: self._buf["z"][: self._n])
    action = property(lambda self: self._buf["action"][: self._n])
    reliability = property(lambda self: self._buf["reliability"][: self._n])
    z_next = property(lambda self: self._buf["z_next"][: self._n])
    source = property(lambda self: self._buf["source"][: self._n])
    episode = property(lambda self: self._buf["episode"][: self._n])
    step = property(lambda self: self._buf["step"][: self._n])

    def __len__(self) -> int:
        return self._n

    @property
    def payload_bytes(self) -> int:
        """Bytes of the arrays retrieval needs: latents, actions, reliability."""
        return self.z.nbytes + self.action.nbytes + self.reliability.nbytes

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
        b["sq"][rows] = np.einsum("nd,nd->n", z, z)
        self._n = start + n
        self._index.add(z)
        return np.arange(start, start + n)

    def replace(self, i: int, z: np.ndarray, action: np.ndarray, z_next: np.ndarray, source: int,
                episode: int = -1, step: int = -1, reliability: float = 1.0) -> None:
        """Overwrite entry ``i`` (capacity-bounded growth)."""
        if not 0 <= i < self._n:
            raise InputError(f"index {i} out of range for a bank of {self._n}")
        z, action, z_next, rel = self._check_rows(np.reshape(z, (1, -1)), np.reshape(action, (1, 3)),
                                                  np.reshape(z_next, (1, -1)), reliability)
        b = self._buf
        b["z"][i], b["action"][i], b["z_next"][i], b["reliability"][i] = z[0], action[0], z_next[0], rel[0]
        b["source"][i], b["episode"][i], b["step"][i] = source, episode, step
        b["sq"][i] = float(z[0] @ z[0])
        if not isinstance(self._index, _Exact):
            self._index.reset(self.z)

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
        d, i = self._index.search(q, int(k), self.z, self._buf["sq"][: self._n])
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

    def provenance(self, i: int) -> Provenance:
        return Provenance(SOURCE_NAMES.get(int(self.source[i]), "unknown"), int(self.episode[i]), int(self.step[i]))

    def with_backend(self, backend: str) -> "KnowledgeBank":
        """The same entries behind another retrieval backend."""
        other = KnowledgeBank(self.dim, backend)
        other.add(self.z, self.action, self.z_next, self.source, self.episode, self.step, self.reliability)
        return other

    def copy(self) -> "KnowledgeBank":
        return self.with_backend(self.backend)

    # -- persistence ---------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> Path:
        arrays = {name: getattr(self, name) for name in self._FIELDS}
        return save_arrays(path, KIND, VERSION, arrays, {"dim": self.dim, "size": len(self)})

    @classmethod
    def load(cls, path: str | os.PathLike, backend: str = "exact", dim: int | None = None) -> "KnowledgeBank":
        from .errors import DataFormatError

        arrays, meta = load_arrays(path, KIND, VERSION)
        stored = int(meta.get("dim", -1))
        if dim is not None and stored != dim:
            raise DataFormatError(f"{path}: bank latent dimension {stored}, expected {dim}")
        bank = cls(stored, backend)
        try:
            bank.add(arrays["z"], arrays["action"], arrays["z_next"], arrays["source"], arrays["episode"],
                     arrays["step"], arrays["reliability"])
        except (KeyError, InputError) as exc:
            raise DataFormatError(f"{path}: malformed knowledge bank ({exc})") from None
        return bank
