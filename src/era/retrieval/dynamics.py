"""Latent dynamics ``z' = Ψ z + Γ a`` and the Lyapunov stability filter."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from era.errors import InputError

#: Singular values of Ψ are clamped to at most this, so ρ(Ψ) ≤ ‖Ψ‖₂ < 1.
SPECTRAL_CAP = 0.99


@dataclass(frozen=True)
class LatentDynamics:
    """``psi`` [D,D], ``gamma`` [D,3] (float32)."""

    psi: np.ndarray
    gamma: np.ndarray

    def predict(self, z: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Predicted successors of ``z`` [B,D] under candidate actions [B,k,3] -> [B,k,D]."""
        return (z @ self.psi.T)[:, None, :] + actions @ self.gamma.T

    def energy_change(self, z: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``ΔV = ‖Ψz + Γa‖² − ‖z‖²`` [B,k] float32 for every candidate.

        Expanded as ``‖Ψz‖² − ‖z‖² + 2 a·(ΓᵀΨz) + aᵀ(ΓᵀΓ)a`` so that no [B,k,D] successor is
        formed: the per-candidate work is in the 3-d action space. Computed in float64 from the
        float32 inputs and rounded to float32 once (so the order of the sums, BLAS's or
        :mod:`era.retrieval.compiled`'s, moves it only at a float32 rounding boundary).
        """
        psi, gamma, gram = self.float64
        z64 = np.asarray(z, np.float64)
        a64 = np.asarray(actions, np.float64)
        p = z64 @ psi.T
        u = p @ gamma  # [B,3]
        base = np.einsum("bd,bd->b", p, p) - np.einsum("bd,bd->b", z64, z64)
        dv = base[:, None] + np.einsum("bkc,bkc->bk", a64, 2.0 * u[:, None, :] + a64 @ gram)
        return dv.astype(np.float32)

    @functools.cached_property
    def float64(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ψ [D,D] and Γ [D,3] as float64 (exact copies) and ``ΓᵀΓ`` [3,3] in float64, made once."""
        psi = np.ascontiguousarray(self.psi, np.float64)
        gamma = np.ascontiguousarray(self.gamma, np.float64)
        return psi, gamma, np.ascontiguousarray(gamma.T @ gamma)


def clamp_spectrum(psi: np.ndarray, cap: float = SPECTRAL_CAP) -> np.ndarray:
    """``U min(S, cap) Vᵀ``: the nearest matrix (in every unitarily invariant norm) with ‖Ψ‖₂ ≤ cap."""
    u, s, vt = np.linalg.svd(psi.astype(np.float64))
    return ((u * np.minimum(s, cap)) @ vt).astype(np.float32)


def fit_dynamics(z: np.ndarray, actions: np.ndarray, z_next: np.ndarray, ridge: float = 1e-3,
                 cap: float = SPECTRAL_CAP) -> LatentDynamics:
    """Ridge least squares ``min ‖[z a] W − z_next‖² + ridge ‖W‖²``, then the spectral clamp on Ψ."""
    z, a, zn = (np.asarray(x, np.float64) for x in (z, actions, z_next))
    if len(z) == 0 or len(z) != len(a) or len(z) != len(zn):
        raise InputError(f"fit_dynamics: expected equal, non-zero row counts, got {len(z)}, {len(a)}, {len(zn)}")
    x = np.concatenate([z, a], axis=1)
    w = np.linalg.solve(x.T @ x + ridge * len(x) * np.eye(x.shape[1]), x.T @ zn)
    d = z.shape[1]
    return LatentDynamics(clamp_spectrum(w[:d].T, cap), w[d:].T.astype(np.float32))


def update_psi(dyn: LatentDynamics, z: np.ndarray, actions: np.ndarray, z_next: np.ndarray,
               ridge: float = 1e-2, cap: float = SPECTRAL_CAP) -> LatentDynamics:
    """Refit Ψ alone with Γ fixed (online refinement), shrunk toward the current Ψ, then clamp.

    Minimises ``‖Z Ψᵀ − (Z' − A Γᵀ)‖² + ridge·n·‖Ψ − Ψ_current‖²``.
    """
    z = np.asarray(z, np.float64)
    if len(z) == 0:
        return dyn
    target = np.asarray(z_next, np.float64) - np.asarray(actions, np.float64) @ dyn.gamma.T.astype(np.float64)
    lam = ridge * len(z)
    prior = dyn.psi.T.astype(np.float64)
    w = np.linalg.solve(z.T @ z + lam * np.eye(z.shape[1]), z.T @ target + lam * prior)
    return LatentDynamics(clamp_spectrum(w.T, cap), dyn.gamma)


def stability_mask(delta_v: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Accept valid candidates with ``ΔV < 0``; where none passes, accept the nearest valid one alone
    (the first valid column: the filter's *forced nearest*). A row with no valid candidate accepts none.

    Returns:
        accepted [B,k] bool, fallback [B] bool (the forced nearest flies).
    """
    if delta_v.shape != valid.shape:
        raise InputError(f"delta_v {delta_v.shape} and valid {valid.shape} disagree")
    accepted = valid & (delta_v < 0)
    forced_nearest = ~accepted.any(axis=1) & valid.any(axis=1)
    if forced_nearest.any():
        rows = np.flatnonzero(forced_nearest)
        accepted[rows, np.argmax(valid[rows], axis=1)] = True
    return accepted, forced_nearest
