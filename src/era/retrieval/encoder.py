"""The DeepSets event encoder ``z = f(E)`` used at decision time.

``z = ρ(Σ_i φ(norm(e_i))) − ρ(0)``: a per-event MLP ``φ: 13 → 128 → 128`` (ReLU), masked sum
pooling (permutation-invariant, and the count of threats matters), an MLP ``ρ: 128 → 128 → 128``,
shifted so that the empty event list encodes to exactly ``0`` and ``V(z) = ‖z‖²`` reads as
threat energy. This module is the NumPy forward that the controller calls; the same weights are
trained by :mod:`era.train.pretrain` (PyTorch), and a test checks both agree.

**Arithmetic.** Weights, activations and latents are float32; every sum (a layer's products and its
bias, the pooling over events) is taken in float64 and rounded to float32 once, at the layer's end.
A product of two float32 values is exact in float64, so the float64 sum of a layer's 128 products
is within a few float64 ulps of the exact sum whatever the order BLAS takes, and its float32
rounding is the same on every CPU and in :mod:`era.retrieval.compiled` (which sums in index order)
unless that sum lies within those few ulps of a float32 rounding boundary (measured: never, on the
values of ``tests/retrieval/test_compiled.py``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from era.codes import EVENT_DIM
from era.errors import InputError
from era.world.events import Observation

#: Parameter names, in the order they are stored.
PARAM_NAMES = ("norm_mean", "norm_std", "phi_w1", "phi_b1", "phi_w2", "phi_b2",
               "rho_w1", "rho_b1", "rho_w2", "rho_b2", "head_w1", "head_b1", "head_w2", "head_b2")


@dataclass(frozen=True)
class EncoderParams:
    """Float32 weights of the encoder (``w`` as [in, out]) plus the event normalisation and the
    imitation head ``head: 128 → 128 → 3`` that predicts the residual action from ``z``."""

    norm_mean: np.ndarray  # [13]
    norm_std: np.ndarray  # [13]
    phi_w1: np.ndarray
    phi_b1: np.ndarray
    phi_w2: np.ndarray
    phi_b2: np.ndarray
    rho_w1: np.ndarray
    rho_b1: np.ndarray
    rho_w2: np.ndarray
    rho_b2: np.ndarray
    head_w1: np.ndarray
    head_b1: np.ndarray
    head_w2: np.ndarray
    head_b2: np.ndarray

    @property
    def latent_dim(self) -> int:
        return self.rho_w2.shape[1]

    @functools.cached_property
    def rho_of_empty(self) -> np.ndarray:
        """``ρ(0)``, the shift that makes the empty list encode to 0 (computed once)."""
        return _rho(self, np.zeros((1, self.rho_w1.shape[0]), self.rho_w1.dtype))

    @functools.cached_property
    def float64(self) -> tuple[np.ndarray, ...]:
        """The φ and ρ weights and biases (``phi_w1`` … ``rho_b2``) as float64 (exact copies), made once."""
        return tuple(np.ascontiguousarray(getattr(self, n), np.float64) for n in PARAM_NAMES[2:10])

    def as_dict(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in PARAM_NAMES}

    @classmethod
    def from_dict(cls, arrays: dict[str, np.ndarray]) -> "EncoderParams":
        """Rebuild from stored arrays, checking names and shapes."""
        missing = [n for n in PARAM_NAMES if n not in arrays]
        if missing:
            raise InputError(f"encoder weights: missing {missing}")
        p = cls(**{n: np.ascontiguousarray(arrays[n], dtype=np.float32) for n in PARAM_NAMES})
        h = p.phi_w1.shape[1]
        expected = {
            "norm_mean": (EVENT_DIM,), "norm_std": (EVENT_DIM,), "phi_w1": (EVENT_DIM, h), "phi_b1": (h,),
            "phi_w2": (h, p.phi_w2.shape[1]), "rho_w1": (p.phi_w2.shape[1], p.rho_w1.shape[1]),
            "rho_w2": (p.rho_w1.shape[1], p.latent_dim), "head_w1": (p.latent_dim, p.head_w1.shape[1]),
            "head_w2": (p.head_w1.shape[1], 3),
        }
        for name, shape in expected.items():
            if getattr(p, name).shape != shape:
                raise InputError(f"encoder weights: {name} has shape {getattr(p, name).shape}, expected {shape}")
        if not all(np.isfinite(getattr(p, n)).all() for n in PARAM_NAMES):
            raise InputError("encoder weights: contain NaN or inf")
        if np.any(p.norm_std <= 0):
            raise InputError("encoder weights: norm_std must be > 0")
        return p


def _layer(x: np.ndarray, w: np.ndarray, b: np.ndarray, relu: bool) -> np.ndarray:
    """``x @ w + b`` (ReLU'd) of float32 ``x``, summed in float64 (``w``, ``b``: float64), rounded to float32."""
    v = (x.astype(np.float64) @ w + b).astype(np.float32)
    return np.where(v > 0, v, np.float32(0)) if relu else v  # +0 where cut (np.maximum keeps a -0)


def _rho(p: EncoderParams, pooled: np.ndarray) -> np.ndarray:
    w = p.float64
    return _layer(_layer(pooled, w[4], w[5], True), w[6], w[7], False)


def encode(p: EncoderParams, obs: Observation) -> np.ndarray:
    """Latent codes [B, latent_dim] float32 of a batch of event lists (empty lists give 0)."""
    return encode_arrays(p, obs.events, obs.mask)


def _phi(p: EncoderParams, events: np.ndarray) -> np.ndarray:
    x = (events.astype(np.float32, copy=False) - p.norm_mean) / p.norm_std
    w = p.float64
    return _layer(_layer(x, w[0], w[1], True), w[2], w[3], True)


def encode_arrays(p: EncoderParams, events: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """:func:`encode` on raw padded arrays ``events [B,K,13]``, ``mask [B,K]``.

    One path for every batch size: only the real events go through ``φ`` (one 2-D product per
    layer, no work on padding) and are summed per list with ``reduceat``; lists with no events
    are exactly 0 by construction. (At batch 1 this is as fast as a padded ``einsum`` pooling,
    at batch 256 ~3x faster; ``era latency`` measures it.)
    """
    B, K = mask.shape
    z = np.zeros((B, p.latent_dim), dtype=np.float32)
    if K == 0:
        return z
    mask = mask.astype(bool, copy=False)
    counts = mask.sum(axis=1)
    live = counts > 0
    c = counts[live]
    if not len(c):
        return z
    h = _phi(p, events[mask])  # [N,H], the real events, list by list
    pooled = np.add.reduceat(h.astype(np.float64), np.cumsum(c) - c, axis=0).astype(np.float32)
    z[live] = _rho(p, pooled) - p.rho_of_empty
    return z


def predict_action(p: EncoderParams, z: np.ndarray) -> np.ndarray:
    """The imitation head's residual action [B,3] for latents ``z`` [B,D]."""
    return np.maximum(z @ p.head_w1 + p.head_b1, 0.0) @ p.head_w2 + p.head_b2
