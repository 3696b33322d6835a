"""``D_phys``, the physical distance between two event lists that the encoder's latent distance is
trained to follow.

``D_phys`` is permutation-invariant: each list is described by its ``dphys_nearest`` nearest
events (intruders, and the ground or a ceiling alike, whose ``|Δp|`` is the ego's distance to
the plane), sorted by ``|Δp|``, each as ``[π, π·unit(Δp), π·Δv/σ_v]`` with proximity
``π = max(0, 1 − d/R)`` (an absent intruder is all zeros, exactly an intruder at the sensing
edge), plus a context ``w·[v_ego/σ_v, unit(Δg)]``; ``D_phys`` is the Euclidean distance of these
descriptors (the context is left out against the empty list).
"""

from __future__ import annotations

import numpy as np

from era.retrieval.config import PretrainConfig
from era.world.events import EGO_VEL, GOAL, REL_POS, REL_VEL


def dphys_descriptors(events: np.ndarray, mask: np.ndarray, cfg: PretrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per list: the entity descriptor [N, 7·nearest] and the context descriptor [N, 6]."""
    N, K = mask.shape
    kn = cfg.dphys_nearest
    ent = np.zeros((N, kn, 7))
    dp = events[..., REL_POS]
    d = np.linalg.norm(dp, axis=-1)
    order = np.argsort(np.where(mask, d, np.inf), axis=1, kind="stable")[:, :kn]
    take = order.shape[1]
    if take:
        d_s = np.take_along_axis(d, order, axis=1)
        m_s = np.take_along_axis(mask, order, axis=1)
        dp_s = np.take_along_axis(dp, order[..., None], axis=1)
        dv_s = np.take_along_axis(events[..., REL_VEL], order[..., None], axis=1)
        prox = np.where(m_s, np.clip(1.0 - d_s / cfg.dphys_radius, 0.0, 1.0), 0.0)
        ent[:, :take, 0] = prox
        ent[:, :take, 1:4] = prox[..., None] * dp_s / np.maximum(d_s, 1e-6)[..., None]
        ent[:, :take, 4:7] = prox[..., None] * dv_s / cfg.dphys_speed_scale
    # context from the first valid event (every event of a list carries the same ego terms)
    first = np.argmax(mask, axis=1) if K else np.zeros(N, np.int64)
    ev0 = events[np.arange(N), first] if K else np.zeros((N, 13))
    g = ev0[:, GOAL]
    ctx = np.concatenate([ev0[:, EGO_VEL] / cfg.dphys_speed_scale,
                          g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-6)], axis=1)
    ctx = ctx * cfg.dphys_context_weight * mask.any(axis=1, keepdims=True)
    return ent.reshape(N, -1), ctx


def dphys(ent_a, ctx_a, ent_b, ctx_b):
    """``D_phys`` between lists a and b (NumPy arrays or torch tensors of descriptors)."""
    return (((ent_a - ent_b) ** 2).sum(-1) + ((ctx_a - ctx_b) ** 2).sum(-1)) ** 0.5
