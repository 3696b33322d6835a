"""Calibrating a bank's coverage confidence (:mod:`era.retrieval.confidence`), at pretraining and
whenever the bank or Ψ changed.

**Calibration** (:func:`calibrate`, at pretraining, and again by :func:`refreshed` when a checkpoint
is written). ``confidence_samples`` entries are drawn (seeded); each one's scene is treated as a
held-out scene: its latent is retrieved against the bank *without the entries of its own episode*
(same source and episode: neighbouring steps of one flight are near-copies), exactly as a new
flight's scene would be. ``D`` is the distance of each sample to its nearest entry of another
episode (stored, sorted: the coverage function); the threshold is the ``confidence_quantile`` (5 %)
quantile of the samples' confidence computed with that retrieval (reliability 1: the calibration
measures coverage, and live reliabilities then lower a decision's confidence on their own). By
construction about 5 % of scenes like the bank's fall back; the rate in a block measures how far
that block lies outside the bank's coverage. The calibration is stored in the checkpoint
(``confidence.npz``) with a fingerprint of the latents, Ψ, Γ, τ and the settings it depends on.

The feature ranges of the bank's scenes (:func:`event_ranges`) are recorded beside it, for the
out-of-range check.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import numpy as np

from era.codes import EVENT_DIM, EVENT_TYPES
from era.retrieval.bank import KnowledgeBank
from era.retrieval.confidence import Calibration, confidence
from era.retrieval.config import ERAConfig
from era.retrieval.dynamics import LatentDynamics, stability_mask
from era.retrieval.selection import fuse, retrieval_weights


def event_ranges(events: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per event type code (``EVENT_TYPES``), the least and largest value of each of the 13 features of
    ``events`` [E,13]: ``(low, high)``, each [types, 13]; a type with no event gets (+inf, −inf)."""
    events = np.asarray(events, np.float64)
    kind = events[:, 0].astype(np.int64) if len(events) else np.zeros(0, np.int64)
    low = np.full((len(EVENT_TYPES), EVENT_DIM), np.inf)
    high = np.full((len(EVENT_TYPES), EVENT_DIM), -np.inf)
    for t in EVENT_TYPES:
        sel = events[kind == t]
        if len(sel):
            low[t], high[t] = sel.min(axis=0), sel.max(axis=0)
    return low, high


def group_keys(bank: KnowledgeBank) -> np.ndarray:
    """[N] one key per (source, episode): the flight an entry comes from."""
    return bank.source.astype(np.int64) * (1 << 32) + bank.episode.astype(np.int64)


def heldout_neighbours(bank: KnowledgeBank, rows: np.ndarray, k: int, chunk: int = 128
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Exact top-k of the latents of entries ``rows`` among the entries of *other* flights.

    Returns:
        squared distances [S,k] (inf where fewer exist) and bank indices [S,k] (-1 there), nearest first.
    """
    z = np.ascontiguousarray(bank.z, dtype=np.float32)
    norms = np.einsum("nd,nd->n", z, z)
    groups = group_keys(bank)
    k_eff = min(k, len(z))
    D_out = np.full((len(rows), k), np.inf)
    I_out = np.full((len(rows), k), -1, dtype=np.int64)
    for s in range(0, len(rows), chunk):
        r = rows[s : s + chunk]
        d = norms[r][:, None] + norms[None, :] - 2.0 * (z[r] @ z.T)
        d = np.maximum(d, 0.0).astype(np.float64)
        d[groups[r][:, None] == groups[None, :]] = np.inf
        part = np.argpartition(d, k_eff - 1, axis=1)[:, :k_eff] if k_eff < len(z) else np.tile(np.arange(len(z)), (len(r), 1))
        dd = np.take_along_axis(d, part, axis=1)
        order = np.argsort(dd, axis=1, kind="stable")
        dd, part = np.take_along_axis(dd, order, axis=1), np.take_along_axis(part, order, axis=1)
        D_out[s : s + len(r), :k_eff] = dd
        I_out[s : s + len(r), :k_eff] = np.where(np.isfinite(dd), part, -1)
    return D_out, I_out


def fingerprint(bank: KnowledgeBank, dynamics: LatentDynamics, tau: float, cfg: ERAConfig) -> str:
    """A digest of everything a calibration depends on."""
    h = hashlib.sha256()
    for a in (bank.z, bank.action, group_keys(bank), dynamics.psi, dynamics.gamma):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(json.dumps({"tau": float(tau), "k": cfg.k, "stability_filter": cfg.stability_filter, "cws": cfg.cws,
                         "cws_threshold": cfg.cws_threshold,
                         "quantile": cfg.confidence_quantile, "samples": cfg.confidence_samples}).encode())
    return h.hexdigest()


def calibrate(bank: KnowledgeBank, dynamics: LatentDynamics, tau: float, cfg: ERAConfig, seed: int = 0,
              ranges: tuple[np.ndarray, np.ndarray] | None = None) -> Calibration:
    """The coverage function and threshold of ``bank`` (see the module docstring); seeded. ``ranges``:
    the feature ranges of the bank's scenes (:func:`event_ranges`; None: no range check)."""
    n = len(bank)
    if n < 2:
        raise ValueError("calibrate needs a bank of at least 2 entries")
    rng = np.random.default_rng(seed)
    rows = np.sort(rng.choice(n, min(cfg.confidence_samples, n), replace=False))
    d, idx = heldout_neighbours(bank, rows, cfg.k)
    found = np.isfinite(d[:, 0])
    if not found.any():  # one flight only: no other episode to hold out against
        d, idx = bank.search(bank.z[rows], min(cfg.k + 1, n))
        d, idx = d[:, 1:], idx[:, 1:]
        found = np.isfinite(d[:, 0])
    d, idx, rows = d[found], idx[found], rows[found]
    valid = idx >= 0
    safe = np.maximum(idx, 0)
    w = retrieval_weights(d, np.ones_like(d), tau)
    actions = bank.action[safe]
    if cfg.stability_filter:
        accepted, _ = stability_mask(dynamics.energy_change(bank.z[rows], actions), valid)
    else:
        accepted = valid.copy()
        accepted[~valid.any(axis=1), 0] = True
    _, cluster, chosen = fuse(actions, w, accepted, cfg.cws, cfg.cws_threshold)
    nn = np.sort(d[:, 0])
    low, high = (None, None) if ranges is None else ranges
    cal = Calibration(nn.astype(np.float64), np.zeros(0), 0.0, cfg.confidence_quantile, n,
                      fingerprint(bank, dynamics, tau, cfg), seed, low, high)
    conf = np.sort(confidence(d, np.ones_like(d), w, accepted, cluster, chosen, valid, cal))
    threshold = float(np.quantile(conf, cfg.confidence_quantile))
    return replace(cal, heldout_confidence=conf, threshold=threshold)


def refreshed(calibration: Calibration | None, bank: KnowledgeBank, dynamics: LatentDynamics, tau: float,
              cfg: ERAConfig) -> Calibration | None:
    """``calibration`` if it still fits the bank, Ψ, Γ and settings; recomputed (same seed) if not;
    None stays None (a checkpoint made before calibrations existed). The feature ranges are kept: they
    are the pretraining data's (online entries keep no event lists in the bank)."""
    if calibration is None or calibration.fingerprint == fingerprint(bank, dynamics, tau, cfg):
        return calibration
    ranges = None if calibration.feature_low is None else (calibration.feature_low, calibration.feature_high)
    return calibrate(bank, dynamics, tau, cfg, calibration.seed, ranges)
