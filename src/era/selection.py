"""Fusing accepted candidates: clustered weighted selection (CWS) or the plain weighted mean
(the paper's "w/o CWS" ablation), DESIGN §4.8."""

from __future__ import annotations

import numpy as np

#: Actions shorter than this (m/s) have no direction: they cluster only with each other.
NULL_ACTION = 1e-6


#: Up to this many rows, the leader loop runs in plain Python (cheaper than array calls).
SMALL_BATCH = 8


def _cluster_rows(cos: list, order: list, accepted: list, threshold: float) -> np.ndarray:
    """The leader clustering of :func:`cluster_actions`, row by row, for small batches."""
    out = []
    for c_row, o_row, a_row in zip(cos, order, accepted):
        ids = [-1] * len(o_row)
        leaders: list[int] = []
        for c in o_row:
            if not a_row[c]:
                continue
            for cid, lead in enumerate(leaders):
                if c_row[c][lead] >= threshold:
                    ids[c] = cid
                    break
            else:
                ids[c] = len(leaders)
                leaders.append(c)
        out.append(ids)
    return np.array(out, dtype=np.int64).reshape(len(cos), -1)


def _heaviest(cluster: list[int], weights: list[float]) -> int:
    """The cluster id with the largest summed weight (ties: more members, then the lower id)."""
    mass: dict[int, list[float]] = {}
    for c, w in zip(cluster, weights):
        if c >= 0:
            m = mass.setdefault(c, [0.0, 0.0])
            m[0] += w
            m[1] += 1
    return max(mass, key=lambda c: (mass[c][0] + 1e-12 * mass[c][1], -c))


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
    if B <= SMALL_BATCH:
        return _cluster_rows(cos.tolist(), order.tolist(), accepted.tolist(), threshold)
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
    w = np.where(accepted, weights, 0.0)
    B, k = w.shape
    if use_cws:
        cluster = cluster_actions(actions, weights, accepted, threshold)
        if B <= SMALL_BATCH:
            chosen = np.array([_heaviest(c, r) for c, r in zip(cluster.tolist(), w.tolist())], dtype=np.int64)
        else:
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
