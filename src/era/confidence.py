"""How far an ERA decision can be trusted, and what flies when it cannot (issue 15, items 3–4).

**Confidence.** Every retrieving decision gets a confidence in [0, 1] from the candidates whose
actions it averages (the *used* ones: those the stability filter accepted, in the chosen CWS
cluster; the nearest alone on the filter's own fallback)::

    confidence = Σ_{r used} ŵ_r · c(d_r) · min(1, ρ_r)

``ŵ`` are the retrieval weights (``softmax(−d²/τ + log ρ)``) renormalised over the used candidates
(the weights of the fused action), ``ρ`` the reliabilities, and ``c(d) = P(D ≥ d)`` the *coverage*
of a squared latent distance ``d``: the share of the bank's own nearest-neighbour distances ``D``
at least as large. A candidate as close to the query as a typical bank entry is to its nearest
neighbour covers it half-way; one farther than every stored nearest-neighbour distance covers
nothing. So the confidence says how close, by the bank's own standard, and how reliable, in
absolute terms, the entries are whose actions are flown; the filter's acceptance enters through
which entries those are (near candidates it rejects do not vouch for the action). A query at a
stored entry's own latent has ``c = 1`` for that entry; a scene unlike anything stored has 0.

The latent distance alone can be fooled: an encoder maps inputs it never saw onto familiar latents
(measured: with the ego under the ground, the ground event above it, the covering bank's nearest
entries were as close as usual and their residuals pushed further down). So a decision whose event
list holds a value outside the range of the bank's own scenes (per event type and feature: e.g.
a ground event above the ego, a ceiling the data never held, a relative speed beyond any stored)
has confidence 0 (reason ``out-of-range``). The ranges are the data set's own, recorded at
pretraining; nothing is tuned.

**Calibration** (:func:`calibrate`, at pretraining, and again whenever the bank or Ψ changed
when a checkpoint is written). ``confidence_samples`` entries are drawn (seeded); each one's
scene is treated as a held-out scene: its latent is retrieved against the bank *without the
entries of its own episode* (same source and episode: neighbouring steps of one flight are
near-copies), exactly as a new flight's scene would be. ``D`` is the distance of each sample to
its nearest entry of another episode (stored, sorted: the coverage function); the threshold is
the ``confidence_quantile`` (5 %) quantile of the samples' confidence computed with that
retrieval (reliability 1: the calibration measures coverage, and live reliabilities then lower a
decision's confidence on their own). By construction about 5 % of scenes like the bank's fall
back; the rate in a block measures how far that block lies outside the bank's coverage. The
calibration is stored in the checkpoint (``confidence.npz``) with a fingerprint of the latents,
Ψ, Γ, τ and the settings it depends on.

**Fallback** (:func:`fallback_commands`). Below the threshold (or when the reliability gate left no
candidate) the decision flies the on-board VPF teacher's command on the same observation. That
command is *unsafe* when, held for ``FallbackConfig.horizon`` (0.5 s) with the ego tracking it
under the acceleration limit and every intruder keeping its observed velocity, a predicted
surface distance (intruders by type radius, the ground and ceiling planes) drops below 0 at one
of ``samples`` instants; then the decision brakes (commands zero velocity) if braking is predicted
to keep a larger minimum clearance, and otherwise still flies the teacher.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numba
import numpy as np

from .bank import KnowledgeBank, retrieval_weights
from .config import CEILING, EVENT_DIM, EVENT_TYPES, GROUND, ERAConfig, to_dict
from .dynamics import LatentDynamics, stability_mask
from .events import Observation
from .io import load_arrays, save_arrays
from .selection import fuse

CAL_FILE = "confidence.npz"
KIND, VERSION = "era-confidence", 1

#: ``Decision.fallback_reason`` codes and their trace names.
REASON_NONE, REASON_LOW_CONFIDENCE, REASON_NO_RELIABLE, REASON_OUT_OF_RANGE = 0, 1, 2, 3
REASONS = (None, "low-confidence", "no-reliable-candidate", "out-of-range")
#: ``Decision.fallback_action`` codes and their trace names.
ACTION_NONE, ACTION_TEACHER, ACTION_BRAKE = 0, 1, 2
ACTIONS = (None, "vpf", "brake")


@dataclass(frozen=True)
class Calibration:
    """A bank's coverage function and confidence threshold (see the module docstring)."""

    nn_distances: np.ndarray
    """[S] sorted squared latent distances from sampled entries to their nearest entry of another episode."""
    heldout_confidence: np.ndarray
    """[S] sorted confidence of the sampled entries' scenes retrieved as held-out scenes."""
    threshold: float
    """Decisions below this confidence fall back."""
    quantile: float
    bank_size: int
    fingerprint: str
    seed: int
    feature_low: np.ndarray | None = None
    """[types, 13] per event type code, the least value of each event feature in the bank's scenes
    (+inf for a type it never held; None: no range check) ..."""
    feature_high: np.ndarray | None = None
    """... and the largest (−inf for a type it never held)."""

    def coverage(self, distances: np.ndarray) -> np.ndarray:
        """``c(d)``: the share of stored nearest-neighbour distances at least as large as ``d`` (inf: 0)."""
        nn = self.nn_distances
        return 1.0 - np.searchsorted(nn, distances, side="left") / len(nn)

    def summary(self) -> dict[str, Any]:
        nn, hc = self.nn_distances, self.heldout_confidence
        return {"threshold": self.threshold, "quantile": self.quantile, "samples": int(len(nn)),
                "bank_size": self.bank_size, "nn_distance_median": float(np.median(nn)),
                "nn_distance_p95": float(np.percentile(nn, 95)),
                "heldout_confidence_median": float(np.median(hc)), "seed": self.seed}

    def save(self, path: str | os.PathLike) -> Path:
        arrays = {"nn_distances": self.nn_distances, "heldout_confidence": self.heldout_confidence}
        if self.feature_low is not None:
            arrays.update(feature_low=self.feature_low, feature_high=self.feature_high)
        return save_arrays(path, KIND, VERSION, arrays,
                           {"threshold": self.threshold, "quantile": self.quantile, "bank_size": self.bank_size,
                            "fingerprint": self.fingerprint, "seed": self.seed})

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Calibration":
        arrays, meta = load_arrays(path, KIND, VERSION)
        return cls(arrays["nn_distances"], arrays["heldout_confidence"], float(meta["threshold"]),
                   float(meta["quantile"]), int(meta["bank_size"]), str(meta["fingerprint"]), int(meta["seed"]),
                   arrays.get("feature_low"), arrays.get("feature_high"))

    def in_range(self, obs: Observation, rows: np.ndarray | None = None) -> np.ndarray:
        """[n] whether every event of each list (of ``rows``, default all) lies inside the bank's ranges."""
        events, mask = (obs.events, obs.mask) if rows is None else (obs.events[rows], obs.mask[rows])
        out = np.ones(len(mask), dtype=bool)
        if self.feature_low is not None:
            _in_range_rows(np.ascontiguousarray(events, np.float64), np.ascontiguousarray(mask, np.bool_),
                           self.feature_low, self.feature_high, out)
        return out


# -- confidence --------------------------------------------------------------------------------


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


@numba.njit(cache=True, nogil=True)
def _in_range_rows(events, mask, low, high, out):  # pragma: no cover - compiled
    n, K = mask.shape
    T, F = low.shape
    for j in range(n):
        ok = True
        for e in range(K):
            if not mask[j, e]:
                continue
            t = int(events[j, e, 0])
            if t < 0 or t >= T:
                ok = False
                break
            for f in range(F):
                v = events[j, e, f]
                if v < low[t, f] or v > high[t, f]:
                    ok = False
                    break
            if not ok:
                break
        out[j] = ok


def used_weights(weights: np.ndarray, accepted: np.ndarray, cluster: np.ndarray, chosen: np.ndarray,
                 valid: np.ndarray) -> np.ndarray:
    """[n,k] the fused action's weights: the retrieval weights of the used candidates (accepted, in
    the chosen cluster; every accepted one without CWS, ``chosen < 0``) renormalised over them
    (members of zero total weight count equally, the fusion's rule); 0 for the others."""
    member = accepted & valid & ((chosen[:, None] < 0) | (cluster == chosen[:, None]))
    w = np.where(member, weights, 0.0)
    total = w.sum(axis=1, keepdims=True)
    w = np.where(total > 0, w, member.astype(float))
    return w / np.maximum(w.sum(axis=1, keepdims=True), 1e-300)


@numba.njit(cache=True, nogil=True)
def _confidence_rows(distances, reliability, weights, accepted, cluster, chosen, valid, nn, out):  # pragma: no cover
    n, k = weights.shape
    S = nn.shape[0]
    for j in range(n):
        total = 0.0
        count = 0
        for r in range(k):
            if accepted[j, r] and valid[j, r] and (chosen[j] < 0 or cluster[j, r] == chosen[j]):
                total += weights[j, r]
                count += 1
        s = 0.0
        for r in range(k):
            if accepted[j, r] and valid[j, r] and (chosen[j] < 0 or cluster[j, r] == chosen[j]):
                w = weights[j, r] / total if total > 0.0 else 1.0 / count
                cover = 1.0 - np.searchsorted(nn, distances[j, r]) / S
                s += w * cover * min(reliability[j, r], 1.0)
        out[j] = s


def confidence(distances: np.ndarray, reliability: np.ndarray, weights: np.ndarray, accepted: np.ndarray,
               cluster: np.ndarray, chosen: np.ndarray, valid: np.ndarray, calibration: Calibration) -> np.ndarray:
    """[n] confidence of n decisions from their [n,k] candidates: squared distances, reliabilities,
    retrieval weights, the filter's accept flags, CWS clusters and chosen cluster ([n]; -1 without
    CWS), and which candidates exist. Equal to ``Σ used_weights · coverage(d) · min(1, ρ)`` (one
    compiled pass, so that it costs a decision a few microseconds)."""
    out = np.empty(len(weights))
    _confidence_rows(np.ascontiguousarray(distances, np.float64), np.ascontiguousarray(reliability, np.float64),
                     np.ascontiguousarray(weights, np.float64), np.ascontiguousarray(accepted, np.bool_),
                     np.ascontiguousarray(cluster, np.int64), np.ascontiguousarray(chosen, np.int64),
                     np.ascontiguousarray(valid, np.bool_), calibration.nn_distances, out)
    return out


# -- calibration -------------------------------------------------------------------------------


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


# -- the fallback --------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _clearance_rows(events, mask, v0, command, t, a_max, r_ego, radii, out):  # pragma: no cover - compiled
    B, K = mask.shape
    for b in range(B):
        g0, g1, g2 = v0[b, 0] - command[b, 0], v0[b, 1] - command[b, 1], v0[b, 2] - command[b, 2]
        L = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        best = np.inf
        for i in range(t.shape[0]):
            tt = t[i]
            if L > 0.0 and tt < L / a_max:
                G = tt - a_max * tt * tt / (2.0 * L)  # the velocity gap closes at a_max ...
            else:
                G = L / (2.0 * a_max)  # ... and is gone
            x = command[b, 0] * tt + g0 * G
            y = command[b, 1] * tt + g1 * G
            z = command[b, 2] * tt + g2 * G
            for e in range(K):
                if not mask[b, e]:
                    continue
                kind = int(events[b, e, 0])
                if kind == GROUND:  # the plane point's height above the predicted ego is events[..., 3] − z
                    sd = z - events[b, e, 3] - r_ego
                elif kind == CEILING:
                    sd = events[b, e, 3] - z - r_ego
                else:  # the intruder's own velocity is Δv + v_ego
                    rx = events[b, e, 1] + (events[b, e, 4] + events[b, e, 7]) * tt - x
                    ry = events[b, e, 2] + (events[b, e, 5] + events[b, e, 8]) * tt - y
                    rz = events[b, e, 3] + (events[b, e, 6] + events[b, e, 9]) * tt - z
                    sd = np.sqrt(rx * rx + ry * ry + rz * rz) - r_ego - radii[min(max(kind, 0), 2)]
                if sd < best:
                    best = sd
        out[b] = best


def predicted_clearance(obs: Observation, command: np.ndarray, cfg: ERAConfig) -> np.ndarray:
    """[B] the least surface distance (m) over the fallback horizon if ``command`` [B,3] is held
    (ego tracking it under ``a_max``; intruders at their observed velocity; planes at rest); inf
    when nothing is in the list."""
    fb = cfg.fallback
    t = fb.horizon * np.arange(1, fb.samples + 1) / fb.samples
    out = np.empty(obs.batch_size)
    _clearance_rows(np.ascontiguousarray(obs.events, np.float64), np.ascontiguousarray(obs.mask, np.bool_),
                    np.ascontiguousarray(obs.ego_velocity, np.float64), np.ascontiguousarray(command, np.float64),
                    t, float(fb.a_max), float(fb.ego_radius), np.asarray(fb.intruder_radius, np.float64), out)
    return out


def fallback_commands(obs: Observation, cfg: ERAConfig) -> tuple[np.ndarray, np.ndarray]:
    """The coverage fallback's commands [B,3] for ``obs`` and which of them brake [B]."""
    from .controllers.vpf import VPFController

    teacher_cfg = cfg.fallback.teacher
    if teacher_cfg.v_max > cfg.v_max:
        teacher_cfg = replace(teacher_cfg, v_max=cfg.v_max)
    command = VPFController(teacher_cfg).act(obs)
    clear = predicted_clearance(obs, command, cfg)
    unsafe = clear < 0.0
    brake = np.zeros(obs.batch_size, dtype=bool)
    if unsafe.any():
        stop = np.zeros_like(command)
        brake = unsafe & (predicted_clearance(obs, stop, cfg) > clear)
        command = np.where(brake[:, None], 0.0, command)
    return command, brake


def settings(cfg: ERAConfig) -> dict[str, Any]:
    """The settings a report should print beside confidence figures."""
    return {"reliability_floor": cfg.reliability_floor, "confidence_fallback": cfg.confidence_fallback,
            "confidence_quantile": cfg.confidence_quantile, "confidence_samples": cfg.confidence_samples,
            "fallback": to_dict(cfg.fallback)}
