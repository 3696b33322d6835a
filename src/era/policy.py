"""The ERA controller: encode → retrieve → filter → fuse, batched, with a trace of every decision.

:func:`decide` is the one pipeline that the benchmark, ``era explain`` and (later) refinement
all call. Empty event lists fly the nominal velocity and retrieve nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .actions import nominal_velocity, speed_clip
from .bank import retrieval_weights
from .checkpoint import Checkpoint
from .config import ERAConfig
from .controllers.base import Controller
from .dynamics import stability_mask
from .encoder import encode_arrays
from .events import Observation, validate
from .selection import fuse


@dataclass(frozen=True)
class Decision:
    """One batched decision. Retrieval arrays cover the engaged rows only (``rows``)."""

    command: np.ndarray  # [B,3] executed velocity
    residual: np.ndarray  # [B,3] fused residual action (0 where not engaged)
    nominal: np.ndarray  # [B,3]
    rows: np.ndarray  # [n] indices of the engaged environments
    z: np.ndarray  # [n,D]
    distances: np.ndarray  # [n,k] squared L2
    indices: np.ndarray  # [n,k] bank indices
    weights: np.ndarray  # [n,k] softmax(−d²/τ + log ρ)
    delta_v: np.ndarray  # [n,k]
    accepted: np.ndarray  # [n,k]
    fallback: np.ndarray  # [n]
    cluster: np.ndarray  # [n,k] (-1: rejected, or CWS off)
    chosen: np.ndarray  # [n] chosen cluster (-1 with CWS off)


# The four stages, each a leaf that only decide() joins (and era latency times one by one).


def stage_encode(ckpt: Checkpoint, obs: Observation, rows: np.ndarray) -> np.ndarray:
    """Latents [n,D] of the engaged rows."""
    if len(rows) == obs.batch_size:
        return encode_arrays(ckpt.encoder, obs.events, obs.mask)
    return encode_arrays(ckpt.encoder, obs.events[rows], obs.mask[rows])


def stage_retrieve(ckpt: Checkpoint, cfg: ERAConfig, z: np.ndarray) -> tuple[np.ndarray, ...]:
    """Top-k neighbours and their weights: (distances, indices, weights, actions [n,k,3])."""
    d, idx = ckpt.bank.search(z, min(cfg.k, len(ckpt.bank)))
    safe_idx = np.maximum(idx, 0)
    w = retrieval_weights(d, ckpt.bank.reliability[safe_idx], ckpt.tau)
    return d, idx, w, ckpt.bank.action[safe_idx]


def stage_filter(ckpt: Checkpoint, cfg: ERAConfig, z: np.ndarray, idx: np.ndarray,
                 actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ΔV of every candidate and the accept / fallback masks."""
    dv = ckpt.dynamics.energy_change(z, actions)
    valid = idx >= 0
    if cfg.stability_filter:
        accepted, fallback = stability_mask(dv, valid)
    else:
        accepted, fallback = valid.copy(), np.zeros(len(z), dtype=bool)
    return dv, accepted, fallback


def decide(ckpt: Checkpoint, cfg: ERAConfig, obs: Observation) -> Decision:
    """Run the ERA pipeline on a batch of observations."""
    nominal = nominal_velocity(obs.goal_delta, cfg.nominal)
    B = obs.batch_size
    residual = np.zeros((B, 3))
    rows = np.nonzero(obs.mask.any(axis=1))[0] if obs.mask.shape[1] else np.zeros(0, np.int64)
    n, k = len(rows), min(cfg.k, len(ckpt.bank))
    if n:
        z = stage_encode(ckpt, obs, rows)
        d, idx, w, actions = stage_retrieve(ckpt, cfg, z)
        dv, accepted, fallback = stage_filter(ckpt, cfg, z, idx, actions)
        fused, cluster, chosen = fuse(actions, w, accepted, cfg.cws, cfg.cws_threshold)
        residual[rows] = fused
    else:
        z = np.zeros((0, ckpt.encoder.latent_dim), np.float32)
        d = w = dv = np.zeros((0, k))
        idx = cluster = np.zeros((0, k), np.int64)
        accepted = np.zeros((0, k), bool)
        fallback = np.zeros(0, bool)
        chosen = np.zeros(0, np.int64)
    command = speed_clip(nominal + residual, cfg.v_max)
    return Decision(command, residual, nominal, rows, z, d, idx, w, dv, accepted, fallback, cluster, chosen)


class ERAController(Controller):
    """ERA behind the Controller contract.

    Args:
        checkpoint: the deployed model.
        cws, stability_filter: override the checkpoint's settings (ablations).
        name: the method name rows carry.
    """

    def __init__(self, checkpoint: Checkpoint, cws: bool | None = None, stability_filter: bool | None = None,
                 name: str = "era"):
        self.checkpoint = checkpoint
        cfg = checkpoint.era
        if cws is not None:
            cfg = replace(cfg, cws=cws)
        if stability_filter is not None:
            cfg = replace(cfg, stability_filter=stability_filter)
        self.config = cfg
        self.name = name
        self.v_max = cfg.v_max
        self._counts = dict.fromkeys(("decisions", "retrievals", "candidates", "rejected", "fallbacks"), 0)
        self.last_decision: Decision | None = None

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        super().reset(seed, batch_size)
        self._counts = dict.fromkeys(self._counts, 0)

    def _decide(self, obs: Observation) -> Decision:
        dec = decide(self.checkpoint, self.config, validate(obs))
        self.last_decision = dec
        c = self._counts
        c["decisions"] += obs.batch_size
        c["retrievals"] += len(dec.rows)
        c["candidates"] += int(dec.accepted.size)
        c["rejected"] += int((~dec.accepted).sum() + dec.fallback.sum()) if self.config.stability_filter else 0
        c["fallbacks"] += int(dec.fallback.sum())
        return dec

    def act(self, obs: Observation) -> np.ndarray:
        return self._decide(obs).command


    def act_with_trace(self, obs: Observation) -> tuple[np.ndarray, list[dict[str, Any]]]:
        dec = self._decide(obs)
        return dec.command, traces(self.checkpoint, dec, obs.batch_size, self.name)

    @property
    def bank_size(self) -> int:
        return len(self.checkpoint.bank)

    @property
    def checkpoint_episodes(self) -> int | None:
        """Refinement episodes behind the checkpoint (0: the expert bank, ERA-0)."""
        return self.checkpoint.meta.get("refinement_episodes")

    def stats(self) -> dict[str, int]:
        """Counts since reset: decisions, retrievals, candidates, filter rejections, fallbacks."""
        return dict(self._counts)


def traces(ckpt: Checkpoint, dec: Decision, batch_size: int, name: str = "era") -> list[dict[str, Any]]:
    """Per-environment explanations of a decision: the retrieved entries with provenance,
    distance, weight, ΔV, accept flag and cluster, the chosen cluster and the fallback flag."""
    out: list[dict[str, Any]] = []
    where = {int(b): j for j, b in enumerate(dec.rows)}
    for b in range(batch_size):
        t: dict[str, Any] = {"controller": name, "nominal": dec.nominal[b].tolist(),
                             "residual": dec.residual[b].tolist(), "command": dec.command[b].tolist()}
        j = where.get(b)
        if j is None:
            t.update(engaged=False, candidates=[], chosen_cluster=None, fallback=False)
        else:
            cands = []
            for r, i in enumerate(dec.indices[j]):
                if i < 0:
                    continue
                p = ckpt.bank.provenance(int(i))
                cands.append({
                    "index": int(i), "source": p.source, "episode": p.episode, "step": p.step,
                    "distance": float(dec.distances[j, r]), "reliability": float(ckpt.bank.reliability[i]),
                    "weight": float(dec.weights[j, r]), "delta_v": float(dec.delta_v[j, r]),
                    "accepted": bool(dec.accepted[j, r]), "cluster": int(dec.cluster[j, r]),
                    "action": ckpt.bank.action[i].tolist(),
                })
            t.update(engaged=True, latent_energy=float(np.dot(dec.z[j], dec.z[j])), candidates=cands,
                     chosen_cluster=int(dec.chosen[j]), fallback=bool(dec.fallback[j]))
        out.append(t)
    return out


def used_entries(dec: Decision, j: int) -> np.ndarray:
    """Bank indices that shaped decision row ``j``: the chosen cluster's members (all accepted
    candidates without CWS; the nearest one on a fallback)."""
    member = dec.accepted[j] & ((dec.cluster[j] == dec.chosen[j]) if dec.chosen[j] >= 0 else True)
    return dec.indices[j][member & (dec.indices[j] >= 0)]
