"""Small vector helpers on [...,3] arrays, cheaper than their generic NumPy counterparts."""

from __future__ import annotations

import numpy as np


def norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis."""
    return np.sqrt(np.einsum("...k,...k->...", v, v))


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product over the last axis."""
    return np.einsum("...k,...k->...", a, b)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (broadcasting)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def unit(v: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """Unit vectors over the last axis; rows of (near) zero norm become ``fallback`` (default +x)."""
    n = norm(v)[..., None]
    fb = np.array([1.0, 0.0, 0.0]) if fallback is None else fallback
    return np.where(n > 1e-9, v / np.maximum(n, 1e-12), fb)
