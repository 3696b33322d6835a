"""ERA's decision, one batch at a time: encode → retrieve (reliability gate) → filter → fuse → confidence
→ verify, with a trace of every decision.

:func:`decide` is the one pipeline that refinement, the benchmark, ``era latency``, ``era explain``
and deployment (:class:`era.controllers.era.ERAController`, whose ``act`` validated the observation)
all call. Empty event lists fly the nominal velocity and retrieve nothing. Candidates below
``ERAConfig.reliability_floor`` are gated out before the softmax; a decision whose confidence
(:mod:`era.retrieval.confidence`) is below the checkpoint's calibrated threshold, or that has no
candidate left, flies the coverage fallback (the on-board VPF teacher, or a brake) instead, flagged
in the decision and its trace. With ``ERAConfig.verify`` the command that would fly is then checked,
with every retrieved alternative, against the event list's forecast (:mod:`era.retrieval.verify`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from era.errors import InputError
from era.forecast.kernels import forecast_events
from era.retrieval.compiled import Pass, Prepared, prepared
from era.retrieval.compiled import run as compiled_pass
from era.retrieval.confidence import (
    ACTION_BRAKE,
    ACTION_TEACHER,
    ACTIONS,
    REASON_LOW_CONFIDENCE,
    REASON_NO_RELIABLE,
    REASON_OUT_OF_RANGE,
    REASONS,
    fallback_commands,
    predicted_clearance,
)
from era.retrieval.confidence import confidence as decision_confidence
from era.retrieval.confidence import used_weights as fused_weights
from era.retrieval.config import ERAConfig
from era.retrieval.dynamics import stability_mask
from era.retrieval.encoder import encode_arrays
from era.retrieval.selection import fuse, members, retrieval_weights
from era.retrieval.verify import (
    CLUSTER,
    ENTRY,
    SEARCHED,
    Verification,
    entry_column,
    finite_or_none,
    layout,
    passed_over,
    verification_trace,
    verify,
)
from era.world.actions import nominal_velocity, speed_clip
from era.world.config import EventConfig, WorldConfig
from era.world.events import Observation
from era.world.probe import warm_up_observation

if TYPE_CHECKING:  # annotations only: a checkpoint holds the bank, so it sits above retrieval
    from era.retrieval.checkpoint import Checkpoint


@dataclass(frozen=True)
class Decision:
    """One batched decision. Retrieval arrays cover the engaged rows only (``rows``)."""

    command: np.ndarray  # [B,3] executed velocity
    residual: np.ndarray  # [B,3] fused residual action (0 where not engaged; the flown command's where verification overrode it)
    nominal: np.ndarray  # [B,3]
    rows: np.ndarray  # [n] indices of the engaged environments
    z: np.ndarray  # [n,D]
    distances: np.ndarray  # [n,k] squared L2
    indices: np.ndarray  # [n,k] bank indices
    weights: np.ndarray  # [n,k] softmax(−d²/τ + log ρ)
    delta_v: np.ndarray  # [n,k]
    accepted: np.ndarray  # [n,k]
    forced_nearest: np.ndarray  # [n] the stability filter accepted none: the nearest candidate alone is used
    cluster: np.ndarray  # [n,k] (-1: rejected, or CWS off)
    chosen: np.ndarray  # [n] chosen cluster (-1 with CWS off)
    gated: np.ndarray | None = None  # [n,k] below the reliability floor (left out of the softmax)
    confidence: np.ndarray | None = None  # [n] (None: the checkpoint has no calibration)
    coverage_fallback_reason: np.ndarray | None = None  # [n] int8 code of era.retrieval.confidence.REASONS (0: none)
    coverage_fallback_action: np.ndarray | None = None  # [n] int8 code of era.retrieval.confidence.ACTIONS (0: retrieved)
    proposal: np.ndarray | None = None  # [B,3] the command before verification (None: not verified)
    verification: Verification | None = None  # the forecast's check of the engaged rows (None: off)

    @property
    def coverage_fallback(self) -> np.ndarray:
        """[n] bool: the coverage fallback flew this row (the retrieved action was not used)."""
        if self.coverage_fallback_action is None:
            return np.zeros(len(self.rows), dtype=bool)
        return self.coverage_fallback_action != 0


# The stages, each a leaf that only decide() joins (and era latency times one by one).


def stage_encode(ckpt: Checkpoint, obs: Observation, rows: np.ndarray) -> np.ndarray:
    """Latents [n,D] of the engaged rows."""
    if len(rows) == obs.batch_size:
        return encode_arrays(ckpt.encoder, obs.events, obs.mask)
    return encode_arrays(ckpt.encoder, obs.events[rows], obs.mask[rows])


def stage_retrieve(ckpt: Checkpoint, cfg: ERAConfig, z: np.ndarray) -> tuple[np.ndarray, ...]:
    """Top-k neighbours and their weights: (distances, indices, weights, actions [n,k,3], reliability
    [n,k], gated [n,k] or None). Gated candidates (below the reliability floor) get weight 0,
    outside the softmax; ``gated`` is None when the gate is off or nothing is below it."""
    d, idx = ckpt.bank.search(z, min(cfg.k, len(ckpt.bank)))
    safe_idx = np.maximum(idx, 0)
    rel = ckpt.bank.reliability[safe_idx]
    gated = None
    if cfg.reliability_floor > 0:
        low = (rel < cfg.reliability_floor) & (idx >= 0)
        gated = low if low.any() else None
    w = retrieval_weights(d if gated is None else np.where(gated, np.inf, d), rel, ckpt.tau)
    return d, idx, w, ckpt.bank.action[safe_idx], rel, gated


def stage_filter(ckpt: Checkpoint, cfg: ERAConfig, z: np.ndarray, actions: np.ndarray,
                 valid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ΔV of every candidate and the accept / forced-nearest masks over the ``valid`` ones (found and
    not gated). Without the filter every valid candidate is accepted; a row with no valid candidate
    accepts none (:func:`decide` flies the coverage fallback there)."""
    dv = ckpt.dynamics.energy_change(z, actions)
    if cfg.stability_filter:
        accepted, forced_nearest = stability_mask(dv, valid)
    else:
        accepted, forced_nearest = valid.copy(), np.zeros(len(valid), bool)
    return dv, accepted, forced_nearest


def stage_fuse(actions: np.ndarray, w: np.ndarray, accepted: np.ndarray, cfg: ERAConfig,
               none_left: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CWS (or the weighted mean) over the rows with an accepted candidate; the ``none_left`` rows
    get no fused action (0), no cluster and no chosen one (-1)."""
    if not none_left.any():
        return fuse(actions, w, accepted, cfg.cws, cfg.cws_threshold)
    n, k = accepted.shape
    fused, cluster, chosen = np.zeros((n, 3)), np.full((n, k), -1, np.int64), np.full(n, -1, np.int64)
    live = np.flatnonzero(~none_left)
    if len(live):
        fused[live], cluster[live], chosen[live] = fuse(actions[live], w[live], accepted[live], cfg.cws,
                                                        cfg.cws_threshold)
    return fused, cluster, chosen


def stage_compiled(prep: Prepared, cfg: ERAConfig, obs: Observation, rows: np.ndarray) -> Pass:
    """Encoder to confidence of the engaged rows in one compiled pass (:mod:`era.retrieval.compiled`)."""
    return compiled_pass(prep, cfg, obs, rows)


def _definition(ckpt: Checkpoint, cfg: ERAConfig, obs: Observation, rows: np.ndarray) -> Pass:
    """Encoder to confidence of the engaged rows through the NumPy stages: the definition of the compiled pass."""
    z = stage_encode(ckpt, obs, rows)
    d, idx, w, actions, rel, gated = stage_retrieve(ckpt, cfg, z)
    found = idx >= 0
    valid = found if gated is None else found & ~gated
    dv, accepted, forced_nearest = stage_filter(ckpt, cfg, z, actions, valid)
    none_left = ~valid.any(axis=1)  # nothing found was reliable enough: no candidate is used
    fused, cluster, chosen = stage_fuse(actions, w, accepted, cfg, none_left)
    conf, inside = np.zeros(len(rows)), np.ones(len(rows), bool)
    cal = ckpt.calibration
    if cal is not None:
        conf = decision_confidence(d, rel, w, accepted, cluster, chosen, found, cal)
        inside = cal.in_range(obs, rows)
        conf = np.where(inside, conf, 0.0)  # a value no stored scene held: not covered, whatever the latent says
    return Pass(z, d, idx, w, actions, rel, np.zeros(idx.shape, bool) if gated is None else gated, dv, accepted,
                forced_nearest, fused, cluster, chosen, conf, inside)


def decide(ckpt: Checkpoint, cfg: ERAConfig, obs: Observation, world: WorldConfig | None = None,
           events: EventConfig | None = None, teacher: Callable[[Observation], np.ndarray] | None = None,
           forecast: Observation | None = None, motion: np.ndarray | None = None, compiled: bool = True) -> Decision:
    """Run the ERA pipeline on a batch of observations; ``world`` / ``events``: the radii, limits,
    planes and sensing radius the verification's forecast uses (the defaults when None); ``teacher``:
    the policy the coverage fallback flies (:func:`era.controllers.era.coverage_teacher`; a decision
    that needs it without one is refused); ``forecast``: the event list the verification forecasts
    (a world model's filtered list of the same batch; ``obs`` when None), while retrieval reads ``obs``,
    and ``motion`` its rows' motion models (:class:`era.forecast.world_model.Belief`; None: constant velocity);
    ``compiled`` (the default): encoder to confidence in one compiled pass (:mod:`era.retrieval.compiled`, bit for
    bit the same decision) where the bank's index has one; false: through the NumPy stages, its definition."""
    nominal = nominal_velocity(obs.goal_delta, cfg.nominal)
    B = obs.batch_size
    residual = np.zeros((B, 3))
    rows = np.flatnonzero(obs.mask.any(axis=1)) if obs.mask.shape[1] else np.zeros(0, np.int64)
    n, k = len(rows), min(cfg.k, len(ckpt.bank))
    conf = gated = None
    reason, action = np.zeros(n, np.int8), np.zeros(n, np.int8)
    if n:
        prep = prepared(ckpt) if compiled else None
        p = _definition(ckpt, cfg, obs, rows) if prep is None else stage_compiled(prep, cfg, obs, rows)
        z, d, idx, w, actions = p.z, p.distances, p.indices, p.weights, p.actions
        dv, accepted, forced_nearest, cluster, chosen = p.delta_v, p.accepted, p.forced_nearest, p.cluster, p.chosen
        gated = p.gated if cfg.reliability_floor > 0 and p.gated.any() else None
        none_left = ~(idx >= 0).any(axis=1) if gated is None else ~((idx >= 0) & ~gated).any(axis=1)
        residual[rows] = p.fused
        cal = ckpt.calibration
        if cal is not None:
            conf = p.confidence
            low = conf < cal.threshold
            if cfg.confidence_fallback and low.any():
                reason = np.where(low, np.where(p.inside, REASON_LOW_CONFIDENCE, REASON_OUT_OF_RANGE), 0).astype(np.int8)
        if none_left.any():
            reason = np.where(none_left, REASON_NO_RELIABLE, reason).astype(np.int8)
        if reason.any():
            fb = np.flatnonzero(reason)
            if teacher is None:
                raise InputError("teacher: the coverage fallback flies a teacher's command and none was given "
                                 "(decide(..., teacher=era.controllers.era.coverage_teacher(cfg)))")
            cmd, brake = fallback_commands(_take(obs, rows[fb]), cfg, teacher)
            residual[rows[fb]] = cmd - nominal[rows[fb]]
            action[fb] = np.where(brake, ACTION_BRAKE, ACTION_TEACHER)
    else:
        z = np.zeros((0, ckpt.encoder.latent_dim), np.float32)
        d = w = dv = np.zeros((0, k))
        idx = cluster = np.zeros((0, k), np.int64)
        accepted = np.zeros((0, k), bool)
        forced_nearest = np.zeros(0, bool)
        chosen = np.zeros(0, np.int64)
        conf = None if ckpt.calibration is None else np.zeros(0)
    command = speed_clip(nominal + residual, cfg.v_max)
    proposal = ver = None
    if cfg.verify and n:
        ver = verify(obs if forecast is None else forecast, rows, command[rows], nominal[rows], actions, w, accepted,
                     cluster, cfg.verification, cfg.v_max, world, events, motion)
        proposal = command.copy()
        overridden = ver.overridden
        if overridden.any():
            over = rows[overridden]
            command[over] = ver.command[overridden]
            residual[over] = command[over] - nominal[over]
    return Decision(command, residual, nominal, rows, z, d, idx, w, dv, accepted, forced_nearest, cluster, chosen,
                    gated, conf, reason, action, proposal, ver)


def compile_kernels(ckpt: Checkpoint, cfg: ERAConfig, world: WorldConfig | None = None,
                    events: EventConfig | None = None, teacher: Callable[[Observation], np.ndarray] | None = None
                    ) -> Decision:
    """Call every compiled kernel a decision can reach once, on :func:`era.world.probe.warm_up_observation`
    (numba compiles them, or loads them from its cache, on a first call): a controller does this when
    made, so that no decision in flight pays for it, the wide search's and the coverage fallback's included.
    Returns the decision on that observation."""
    obs = warm_up_observation()
    decide(ckpt, cfg, obs, world, events, teacher, compiled=False)  # the definition's kernels (other backends fly them)
    dec = decide(ckpt, cfg, obs, world, events, teacher)  # the compiled pass (the default, where the bank has one)
    rows = np.zeros(1, np.int64)
    forecast_events(obs, rows, obs.ego_velocity[:, None], obs.ego_velocity, cfg.verification.planner, cfg.v_max,
                    world, events)  # the wide search's entry to the forecast
    predicted_clearance(obs, np.zeros((1, 3)), cfg)  # the coverage fallback's check
    return dec


def _take(obs: Observation, rows: np.ndarray) -> Observation:
    """Rows of an already validated observation."""
    return Observation(obs.events[rows], obs.mask[rows], obs.ego_velocity[rows], obs.goal_delta[rows])


def traces(ckpt: Checkpoint, dec: Decision, batch_size: int, name: str = "era") -> list[dict[str, Any]]:
    """Per-environment explanations of a decision: the retrieved entries with provenance,
    distance, weight, ΔV, accept flag, reliability gate and cluster, the chosen cluster, the
    filter's ``forced_nearest`` flag, the decision's ``confidence`` and, when the coverage fallback
    flew, ``coverage_fallback_reason`` (``low-confidence`` / ``no-reliable-candidate``) and
    ``coverage_fallback_command`` (``vpf`` / ``brake``; None otherwise).

    ``weight`` is the retrieval softmax over the top k; ``used`` marks the candidates the fused
    action averages (:func:`used_entries`) and ``used_weight`` their weights renormalised over
    them (summing to 1; 0 for the others), so ``residual = Σ used_weight · action`` unless the
    coverage fallback flew (then nothing is used and the residual is the fallback's)."""
    out: list[dict[str, Any]] = []
    where = {int(b): j for j, b in enumerate(dec.rows)}
    used, used_w = used_weights(dec)
    for b in range(batch_size):
        t: dict[str, Any] = {"controller": name, "nominal": dec.nominal[b].tolist(),
                             "residual": dec.residual[b].tolist(), "command": dec.command[b].tolist()}
        j = where.get(b)
        if j is None:
            if dec.verification is not None:
                t["verification"] = None
            t.update(engaged=False, candidates=[], chosen_cluster=None, forced_nearest=False, confidence=None,
                     coverage_fallback_reason=None, coverage_fallback_command=None)
        else:
            cands = []
            for r, i in enumerate(dec.indices[j]):
                if i < 0:
                    continue
                p = ckpt.bank.provenance(int(i))
                cands.append({
                    "index": int(i), "source": p.source, "episode": p.episode, "step": p.step, "span": p.span,
                    "distance": float(dec.distances[j, r]), "reliability": float(ckpt.bank.reliability[i]),
                    "weight": float(dec.weights[j, r]), "delta_v": float(dec.delta_v[j, r]),
                    "accepted": bool(dec.accepted[j, r]), "cluster": int(dec.cluster[j, r]),
                    "gated": bool(dec.gated is not None and dec.gated[j, r]),
                    "used": bool(used[j, r]), "used_weight": float(used_w[j, r]),
                    "action": ckpt.bank.action[i].tolist(),
                })
            ver = dec.verification
            if ver is not None:
                for cand, r in zip(cands, (r for r, i in enumerate(dec.indices[j]) if i >= 0)):
                    c = entry_column(r)
                    hit = bool(ver.valid[j, c] and np.isfinite(ver.contact_time[j, c]))
                    cand.update(verified=bool(ver.valid[j, c]), flown=bool(ver.flown[j] == c),
                                predicted_min_clearance=finite_or_none(ver.min_clearance[j, c]),
                                predicted_contact_s=finite_or_none(ver.contact_time[j, c]),
                                predicted_contact_code=int(ver.contact_kind[j, c]) if hit else None,
                                predicted_contact_range=finite_or_none(ver.contact_range[j, c]) if hit else None,
                                passed_over=passed_over(ver, j, c) if ver.valid[j, c] else None)
                t["verification"] = verification_trace(ver, j)
            t.update(engaged=True, latent_energy=float(np.dot(dec.z[j], dec.z[j])), candidates=cands,
                     chosen_cluster=int(dec.chosen[j]), forced_nearest=bool(dec.forced_nearest[j]),
                     confidence=None if dec.confidence is None else float(dec.confidence[j]),
                     coverage_fallback_reason=None if dec.coverage_fallback_reason is None
                     else REASONS[int(dec.coverage_fallback_reason[j])],
                     coverage_fallback_command=None if dec.coverage_fallback_action is None
                     else ACTIONS[int(dec.coverage_fallback_action[j])])
        out.append(t)
    return out


def proposal_entries(dec: Decision, j: int) -> np.ndarray:
    """Bank indices that shaped the proposal of decision row ``j`` (what flies without verification):
    the chosen cluster's members (all accepted candidates without CWS; the nearest one on a filter
    fallback; none when the coverage fallback flew)."""
    if dec.coverage_fallback[j]:
        return np.zeros(0, dtype=dec.indices.dtype)
    member = members(dec.accepted[j], dec.cluster[j], dec.chosen[j])
    return dec.indices[j][member & (dec.indices[j] >= 0)]


def used_entries(dec: Decision, j: int) -> np.ndarray:
    """Bank indices that shaped the command that flew on decision row ``j``: the proposal's
    (:func:`proposal_entries`), or, where verification flew another candidate, that entry or that
    cluster's members (none for the nominal, the brake or the wide search)."""
    ver = dec.verification
    if ver is None or not ver.overridden[j]:
        return proposal_entries(dec, j)
    c = int(ver.flown[j])
    kind, slot = layout(dec.indices.shape[1])
    if c != SEARCHED and kind[c] == ENTRY:
        return dec.indices[j, slot[c]:slot[c] + 1]
    if c != SEARCHED and kind[c] == CLUSTER:
        member = members(dec.accepted[j], dec.cluster[j], slot[c])
        return dec.indices[j][member & (dec.indices[j] >= 0)]
    return np.zeros(0, dtype=dec.indices.dtype)


def used_weights(dec: Decision) -> tuple[np.ndarray, np.ndarray]:
    """Which candidates the fused action averages, and their weights renormalised over them:
    ``(used [n,k] bool, weight [n,k])``, each used row summing to 1 (the fusion's own rule:
    members of zero total weight count equally)."""
    if not len(dec.rows):
        return np.zeros(dec.accepted.shape, bool), np.zeros(dec.accepted.shape)
    valid = (dec.indices >= 0) & ~dec.coverage_fallback[:, None]
    member = members(dec.accepted, dec.cluster, dec.chosen) & valid
    return member, fused_weights(dec.weights, dec.accepted, dec.cluster, dec.chosen, valid)

