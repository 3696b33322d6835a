"""Weighting and fusing the retrieved candidates: the retrieval softmax, then clustered weighted
selection (CWS) or the plain weighted mean (the paper's "w/o CWS" ablation).

One implementation for every batch size: a compiled (numba) loop over the rows and, inside a
row, over the k candidates in float64. A single decision costs a few microseconds there; the
former split (plain Python for small batches, NumPy arrays for large ones) cost ~19 µs and
~120 µs at batch 1 respectively, almost all per-call overhead (``era latency`` measures it).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from era.errors import InputError

#: Actions shorter than this (m/s) have no direction: they cluster only with each other.
NULL_ACTION = 1e-6


def members(accepted: np.ndarray, cluster: np.ndarray, chosen: np.ndarray) -> np.ndarray:
    """The candidates a fused action averages ([n,k], or [k] for one row): accepted and in the chosen
    cluster (every accepted one without CWS, ``chosen < 0``); the one definition of a used candidate."""
    chosen = np.asarray(chosen)[..., None]
    return accepted & ((chosen < 0) | (cluster == chosen))


def retrieval_weights(distances: np.ndarray, reliability: np.ndarray, tau: float) -> np.ndarray:
    """``softmax(−d²/τ + log ρ)`` over the last axis, float32; ``distances`` are squared L2 (inf: missing).

    Computed by :func:`_weight_rows` in float64 (``math.log``, ``math.exp``: no NumPy SIMD loop, which
    NumPy picks by CPU) and rounded to float32; :mod:`era.retrieval.compiled` calls the same kernel."""
    d = np.asarray(distances)
    flat_d = np.ascontiguousarray(d.reshape(-1, d.shape[-1]), np.float64)
    flat_r = np.ascontiguousarray(np.broadcast_to(reliability, d.shape).reshape(flat_d.shape), np.float64)
    out = np.empty(flat_d.shape, np.float32)
    _weight_rows(flat_d, flat_r, float(tau), out)
    return out.reshape(d.shape)


@numba.njit(cache=True, nogil=True)
def _weight_row(d, rel, tau, logits, out):  # pragma: no cover - compiled
    """One row of :func:`retrieval_weights`: ``d``, ``rel`` [k] float64 (``d`` inf: left out), ``out`` [k] float32;
    the logits' maximum subtracted, their exponentials summed in index order."""
    k = d.shape[0]
    top = -np.inf
    for c in range(k):
        if d[c] < np.inf:
            logits[c] = -d[c] / tau + math.log(max(rel[c], 1e-30))
            top = max(top, logits[c])
        else:
            logits[c] = -np.inf
    total = 0.0
    for c in range(k):
        if logits[c] > -np.inf:
            logits[c] = math.exp(logits[c] - top)
            total += logits[c]
        else:
            logits[c] = 0.0
    for c in range(k):
        out[c] = np.float32(logits[c] / total) if total > 0.0 else np.float32(0.0)


@numba.njit(cache=True, nogil=True)
def _weight_rows(d, rel, tau, out):  # pragma: no cover - compiled
    """:func:`_weight_row` on every row of ``d``, ``rel`` [n,k] float64 into ``out`` [n,k] float32."""
    logits = np.empty(d.shape[1])
    for j in range(d.shape[0]):
        _weight_row(d[j], rel[j], tau, logits, out[j])


@numba.njit(cache=True, nogil=True)
def _fuse_rows(actions, weights, accepted, use_cws, threshold, out, cluster, chosen):  # pragma: no cover - compiled
    """The rows of :func:`fuse` (float64 throughout, candidates summed in index order).
    Returns the first row with no accepted candidate, or -1."""
    B, k = weights.shape
    w = np.empty(k)
    norms = np.empty(k)
    order = np.empty(k, np.int64)
    leaders = np.empty(k, np.int64)
    mass = np.empty(k)
    size = np.empty(k, np.int64)
    wm = np.empty(k)
    for b in range(B):
        n_acc = 0
        for c in range(k):
            w[c] = weights[b, c] if accepted[b, c] else 0.0
            cluster[b, c] = -1
            if accepted[b, c]:
                order[n_acc] = c  # accepted candidates in index order ...
                n_acc += 1
        if n_acc == 0:
            return b
        chosen[b] = -1
        if use_cws:
            # ... sorted by decreasing weight, ties by index (a stable insertion sort)
            for i in range(1, n_acc):
                c = order[i]
                j = i - 1
                while j >= 0 and w[order[j]] < w[c]:
                    order[j + 1] = order[j]
                    j -= 1
                order[j + 1] = c
            for c in range(k):
                a0, a1, a2 = actions[b, c, 0], actions[b, c, 1], actions[b, c, 2]
                norms[c] = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            n_lead = 0
            for i in range(n_acc):
                c = order[i]
                cid = -1
                for lid in range(n_lead):
                    lead = leaders[lid]
                    nu, nv = norms[c], norms[lead]
                    if nu < NULL_ACTION or nv < NULL_ACTION:
                        cos = 1.0 if (nu < NULL_ACTION and nv < NULL_ACTION) else 0.0
                    else:
                        cos = (actions[b, c, 0] * actions[b, lead, 0] + actions[b, c, 1] * actions[b, lead, 1]
                               + actions[b, c, 2] * actions[b, lead, 2]) / (nu * nv)
                    if cos >= threshold:
                        cid = lid
                        break
                if cid < 0:
                    cid = n_lead
                    leaders[n_lead] = c
                    n_lead += 1
                cluster[b, c] = cid
            for lid in range(n_lead):
                mass[lid] = 0.0
                size[lid] = 0
            for c in range(k):
                if cluster[b, c] >= 0:
                    mass[cluster[b, c]] += w[c]
                    size[cluster[b, c]] += 1
            # the heaviest cluster; all-zero weights (tiny reliabilities) fall back to size, then the lower id
            best, best_mass = 0, mass[0] + 1e-12 * size[0]
            for lid in range(1, n_lead):
                m = mass[lid] + 1e-12 * size[lid]
                if m > best_mass:
                    best, best_mass = lid, m
            chosen[b] = best
        total = 0.0
        for c in range(k):
            member = (cluster[b, c] == chosen[b]) if use_cws else accepted[b, c]
            wm[c] = w[c] if member else 0.0
            total += wm[c]
        if total <= 0.0:  # members with zero total weight: plain mean of the members
            total = 0.0
            for c in range(k):
                member = (cluster[b, c] == chosen[b]) if use_cws else accepted[b, c]
                wm[c] = 1.0 if member else 0.0
                total += wm[c]
        for d in range(3):
            s = 0.0
            for c in range(k):
                s += wm[c] * actions[b, c, d]
            out[b, d] = s / total
    return -1


def _run(actions: np.ndarray, weights: np.ndarray, accepted: np.ndarray, use_cws: bool,
         threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    B, k = np.shape(weights)
    out = np.empty((B, 3))
    cluster = np.empty((B, k), np.int64)
    chosen = np.empty(B, np.int64)
    bad = _fuse_rows(np.ascontiguousarray(actions, np.float64), np.ascontiguousarray(weights, np.float64),
                     np.ascontiguousarray(accepted, np.bool_), bool(use_cws), float(threshold), out, cluster, chosen)
    if bad >= 0:
        rows = np.nonzero(~np.asarray(accepted, bool).any(axis=1))[0].tolist()
        raise InputError(f"accepted: rows {rows} have no accepted candidate")
    return out, cluster, chosen


def cluster_actions(actions: np.ndarray, weights: np.ndarray, accepted: np.ndarray,
                    threshold: float = 0.8) -> np.ndarray:
    """Leader clustering by cosine similarity, heaviest candidate first.

    Each accepted candidate, in order of decreasing weight (ties by index), joins the first
    cluster whose leader has cosine similarity ≥ ``threshold`` with it, or leads a new one.
    Actions shorter than ``NULL_ACTION`` cluster only with each other.

    Returns:
        cluster ids [B,k] (0, 1, ... in order of creation; -1 for rejected candidates).
    """
    acc = np.asarray(accepted, bool).copy()
    acc[:, 0] |= ~acc.any(axis=1)  # a row with nothing accepted: clustered as if its nearest were
    cluster = _run(actions, weights, acc, True, threshold)[1]
    return np.where(np.asarray(accepted, bool), cluster, -1)


def fuse(actions: np.ndarray, weights: np.ndarray, accepted: np.ndarray, use_cws: bool = True,
         threshold: float = 0.8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fused residual action [B,3].

    With CWS, the cluster with the largest summed weight wins and its members are averaged by
    weight; without, all accepted candidates are. Every row needs one accepted candidate.

    Args:
        actions: [B,k,3] candidate actions; weights: [B,k]; accepted: [B,k] bool.

    Returns:
        (action [B,3] float64, cluster ids [B,k], chosen cluster [B]; -1 everywhere without CWS).
    """
    return _run(actions, weights, accepted, use_cws, threshold)
