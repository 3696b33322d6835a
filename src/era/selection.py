"""Fusing accepted candidates: clustered weighted selection (CWS) or the plain weighted mean
(the paper's "w/o CWS" ablation), DESIGN §4.8."""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError

#: Actions shorter than this (m/s) have no direction: they cluster only with each other.
NULL_ACTION = 1e-6


#: Up to this many rows, :func:`fuse` runs in plain Python: a flight loop's single decision
#: costs a few microseconds there instead of dozens of small array calls.
SMALL_BATCH = 8


def _cosine(u: list[float], v: list[float], nu: float, nv: float) -> float:
    """Cosine similarity of two 3-vectors with the null-action convention of :func:`cluster_actions`."""
    if nu < NULL_ACTION or nv < NULL_ACTION:
        return 1.0 if (nu < NULL_ACTION and nv < NULL_ACTION) else 0.0
    return (u[0] * v[0] + u[1] * v[1] + u[2] * v[2]) / (nu * nv)


def _fuse_row(acts: list, w: list[float], acc: list[bool], use_cws: bool,
              threshold: float) -> tuple[list[float], list[int], int]:
    """:func:`fuse` for one row of k candidates, in plain Python (same rules, float64)."""
    k = len(acts)
    w = [wi if ai else 0.0 for wi, ai in zip(w, acc)]
    ids = [-1] * k
    chosen = -1
    if use_cws:
        norms = [math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]) for a in acts]
        order = sorted((c for c in range(k) if acc[c]), key=lambda c: -w[c])  # stable: ties by index
        leaders: list[int] = []
        for c in order:
            for cid, lead in enumerate(leaders):
                if _cosine(acts[c], acts[lead], norms[c], norms[lead]) >= threshold:
                    ids[c] = cid
                    break
            else:
                ids[c] = len(leaders)
                leaders.append(c)
        mass = [0.0] * len(leaders)
        size = [0] * len(leaders)
        for c in range(k):
            if ids[c] >= 0:
                mass[ids[c]] += w[c]
                size[ids[c]] += 1
        # the heaviest cluster; all-zero weights (tiny reliabilities) fall back to size, then the lower id
        chosen = max(range(len(leaders)), key=lambda c: (mass[c] + 1e-12 * size[c], -c))
        member = [i == chosen for i in ids]
    else:
        member = list(acc)
    wm = [wi if m else 0.0 for wi, m in zip(w, member)]
    total = sum(wm)
    if total <= 0:  # members with zero total weight: plain mean of the members
        wm = [1.0 if m else 0.0 for m in member]
        total = sum(wm)
    out = [sum(wm[c] * acts[c][d] for c in range(k)) / total for d in range(3)]
    return out, ids, chosen


def cluster_actions(actions: np.ndarray, weights: np.ndarray, accepted: np.ndarray,
                    threshold: float = 0.8) -> np.ndarray:
    """Leader clustering by cosine similarity, heaviest candidate first.

    Each accepted candidate, in order of decreasing weight, joins the first cluster whose
    leader has cosine similarity ≥ ``threshold`` with it, or leads a new one. Vectorised over
    the batch; the loop runs over the k candidates only.

    Returns:
        cluster ids [B,k] (0, 1, ... in order of creation; -1 for rejected candidates).
    """
    B, k, _ = actions.shape
    norm = np.sqrt(np.einsum("bkd,bkd->bk", actions, actions))
    null = norm < NULL_ACTION
    unit = actions / np.maximum(norm, NULL_ACTION)[..., None]
    cos = np.einsum("bid,bjd->bij", unit, unit)
    both_null = null[:, :, None] & null[:, None, :]
    cos = np.where(both_null, 1.0, np.where(null[:, :, None] | null[:, None, :], 0.0, cos))
    order = np.argsort(np.where(accepted, -weights, np.inf), axis=1, kind="stable")
    cluster = np.full((B, k), -1, dtype=np.int64)
    leaders = np.full((B, k), -1, dtype=np.int64)  # leader candidate index of each cluster
    n_clusters = np.zeros(B, dtype=np.int64)
    rows = np.arange(B)
    for r in range(k):
        c = order[:, r]
        live = accepted[rows, c]
        lead_ok = leaders >= 0
        sim = np.where(lead_ok, cos[rows[:, None], c[:, None], np.maximum(leaders, 0)], -np.inf)
        joins = sim >= threshold
        first = np.argmax(joins, axis=1)
        has = joins.any(axis=1)
        new_id = n_clusters
        cid = np.where(has, first, new_id)
        cluster[rows[live], c[live]] = cid[live]
        opens = live & ~has
        leaders[rows[opens], new_id[opens]] = c[opens]
        n_clusters = n_clusters + opens
    return cluster


def fuse(actions: np.ndarray, weights: np.ndarray, accepted: np.ndarray, use_cws: bool = True,
         threshold: float = 0.8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fused residual action [B,3].

    With CWS, the cluster with the largest summed weight wins and its members are averaged by
    weight; without, all accepted candidates are. Every row needs one accepted candidate.

    Returns:
        (action [B,3], cluster ids [B,k], chosen cluster [B]; -1 everywhere without CWS).
    """
    B, k = weights.shape
    if not accepted.any(axis=1).all():
        raise InputError(f"accepted: rows {np.nonzero(~accepted.any(axis=1))[0].tolist()} have no accepted candidate")
    if B <= SMALL_BATCH:
        rows = [_fuse_row(a, w, acc, use_cws, threshold)
                for a, w, acc in zip(actions.tolist(), weights.tolist(), accepted.tolist())]
        return (np.array([r[0] for r in rows], dtype=np.float64).reshape(B, 3),
                np.array([r[1] for r in rows], dtype=np.int64).reshape(B, k),
                np.array([r[2] for r in rows], dtype=np.int64))
    w = np.where(accepted, weights, 0.0)
    if use_cws:
        cluster = cluster_actions(actions, weights, accepted, threshold)
        onehot = cluster[..., None] == np.arange(k)[None, None, :]
        mass = np.einsum("bk,bkc->bc", w, onehot)
        # a cluster of all-zero weights (tiny reliabilities) still has members: break ties by size
        mass = mass + 1e-12 * onehot.sum(axis=1)
        chosen = np.argmax(mass, axis=1)
        member = cluster == chosen[:, None]
    else:
        cluster = np.full((B, k), -1, dtype=np.int64)
        chosen = np.full(B, -1, dtype=np.int64)
        member = accepted
    wm = np.where(member, w, 0.0)
    total = wm.sum(axis=1, keepdims=True)
    # members with zero total weight: plain mean of the members
    wm = np.where(total > 0, wm, member.astype(float))
    total = wm.sum(axis=1, keepdims=True)
    action = np.einsum("bk,bkd->bd", wm / total, actions)
    return action, cluster, chosen
