"""How far an ERA decision can be trusted, and what flies when it cannot.

**Confidence.** Every retrieving decision gets a confidence in [0, 1] from the candidates whose
actions it averages (the *used* ones: those the stability filter accepted, in the chosen CWS
cluster; the nearest alone where the filter forced it)::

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

**Calibration** (the coverage function and the threshold, at pretraining) is
:mod:`era.retrieval.calibration`.

**Fallback** (:func:`fallback_commands`). Below the threshold (or when the reliability gate left no
candidate) the decision flies the on-board VPF teacher's command on the same observation. That
command is *unsafe* when, held for ``CoverageFallbackConfig.horizon`` (0.5 s) with the ego tracking it
under the acceleration limit and every intruder keeping its observed velocity, a predicted
surface distance (intruders by type radius, the ground and ceiling planes) drops below 0 at one
of ``samples`` instants; then the decision brakes (commands zero velocity) if braking is predicted
to keep a larger minimum clearance, and otherwise still flies the teacher.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numba
import numpy as np

from era.artifacts.io import load_arrays, save_arrays
from era.codes import CEILING, GROUND
from era.config import to_dict
from era.retrieval.config import ERAConfig
from era.retrieval.selection import members
from era.world.events import Observation

CAL_FILE = "confidence.npz"
KIND, VERSION = "era-confidence", 1

#: ``Decision.coverage_fallback_reason`` codes and their trace names.
REASON_NONE, REASON_LOW_CONFIDENCE, REASON_NO_RELIABLE, REASON_OUT_OF_RANGE = 0, 1, 2, 3
REASONS = (None, "low-confidence", "no-reliable-candidate", "out-of-range")
#: ``Decision.coverage_fallback_action`` codes and their trace names.
ACTION_NONE, ACTION_TEACHER, ACTION_BRAKE = 0, 1, 2
ACTIONS = (None, "vpf", "brake")


@dataclass(frozen=True)
class Calibration:
    """A bank's coverage function and confidence threshold (made by :func:`era.retrieval.calibration.calibrate`)."""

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
    member = members(accepted, cluster, chosen) & valid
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


# -- the coverage fallback -------------------------------------------------------------------------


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
    fb = cfg.coverage_fallback
    t = fb.horizon * np.arange(1, fb.samples + 1) / fb.samples
    out = np.empty(obs.batch_size)
    _clearance_rows(np.ascontiguousarray(obs.events, np.float64), np.ascontiguousarray(obs.mask, np.bool_),
                    np.ascontiguousarray(obs.ego_velocity, np.float64), np.ascontiguousarray(command, np.float64),
                    t, float(fb.a_max), float(fb.ego_radius), np.asarray(fb.intruder_radius, np.float64), out)
    return out


def fallback_commands(obs: Observation, cfg: ERAConfig,
                      teacher: Callable[[Observation], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The coverage fallback's commands [B,3] for ``obs`` and which of them brake [B]: ``teacher``'s
    command (the caller's policy, e.g. :func:`era.controllers.era.coverage_teacher`), or a brake where
    that is predicted to make contact and braking is predicted clearer."""
    command = np.asarray(teacher(obs), np.float64)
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
            "coverage_fallback": to_dict(cfg.coverage_fallback)}
