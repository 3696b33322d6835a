"""Verified retrieval: ERA's candidates checked against the event list's forecast before one flies.

After fusion, each engaged row's candidates are predicted over the planner's horizon on the event
list alone (:func:`era.retrieval.forecast.scene_from_events`) and scored with the planner's cost:

- the **proposal** (the fused action, or what the coverage fallback flies),
- each **accepted entry**'s action (``nominal + a``),
- each **CWS cluster**'s weighted mean (the fusion's own weights),
- the **nominal** velocity and a **brake** (zero velocity).

The rule, per row (``VerifyConfig``):

1. A candidate is *eligible* when it is predicted contact-free, or when none is. Among the
   eligible, one is *acceptable* when its safety cost (collision and warning terms) is within
   ``slack`` of the smallest.
2. The proposal flies when it is acceptable.
3. Otherwise, when every retrieved candidate (proposal, entries, clusters) is predicted to make
   contact and ``search`` is on, the planner's wide search decides (its cheapest contact-free
   command, or its cheapest when none is).
4. Otherwise the cheapest acceptable retrieved candidate flies, or, if none is acceptable, the
   cheapest acceptable of the nominal and the brake.

So a candidate predicted to make contact never flies while one predicted contact-free exists. One
batched forecast scores every candidate of every row; the wide search runs on the rows that need
it only.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from era.codes import BIRD, DRONE, STATIC
from era.controllers.config import OracleConfig
from era.retrieval.config import VerifyConfig
from era.retrieval.forecast import (
    BODY_CEILING,
    BODY_GROUND,
    BODY_NONE,
    direction_pattern,
    predict,
    scene_from_events,
    score,
    search_candidates,
)
from era.world.actions import speed_clip
from era.world.config import EventConfig, WorldConfig
from era.world.events import Observation

#: Candidate kinds, in the layout's order: proposal, k entries, k clusters, nominal, brake.
PROPOSAL, ENTRY, CLUSTER, NOMINAL, BRAKE = 0, 1, 2, 3, 4
KIND_NAMES = ("proposal", "entry", "cluster", "nominal", "brake")
#: ``Verification.flown`` when the wide search's command flew.
SEARCHED = -1


@dataclass(frozen=True)
class Verification:
    """The check of a decision's engaged rows (``Decision.rows``), candidates laid out as
    proposal, entries 0..k-1, clusters 0..k-1, nominal, brake (:func:`layout`)."""

    commands: np.ndarray  # [n,C,3] candidate velocity commands (m/s)
    valid: np.ndarray  # [n,C] a real candidate (an accepted entry, a formed cluster)
    safety: np.ndarray  # [n,C] predicted collision + warning cost (inf: not a candidate)
    cost: np.ndarray  # [n,C] the planner's whole cost (inf: not a candidate)
    min_clearance: np.ndarray  # [n,C] smallest predicted surface clearance over the horizon (m)
    contact_time: np.ndarray  # [n,C] first predicted contact (s; inf: none)
    contact_body: np.ndarray  # [n,C] the event row met (forecast.BODY_* for planes and none)
    contact_kind: np.ndarray  # [n,C] its type code (forecast.BODY_* for planes and none)
    contact_range: np.ndarray  # [n,C] its centre distance now (m; the ego's altitude for the ground; nan: none)
    flown: np.ndarray  # [n] the candidate that flies (SEARCHED: the wide search's command)
    command: np.ndarray  # [n,3] what flies
    unsafe_proposal: np.ndarray  # [n] bool: the proposal is predicted to make contact
    searched: np.ndarray  # [n] bool: the wide search ran
    scored: np.ndarray  # [n] candidates scored (the local ones plus the search's)

    @property
    def overridden(self) -> np.ndarray:
        """[n] bool: something other than the proposal flies."""
        return self.flown != PROPOSAL


def layout(k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(kind, slot)`` [2k+3] of the candidate columns: the kind code and the entry / cluster index."""
    kind = np.array([PROPOSAL] + [ENTRY] * k + [CLUSTER] * k + [NOMINAL, BRAKE])
    slot = np.concatenate([[0], np.arange(k), np.arange(k), [0, 0]])
    return kind, slot


def entry_column(r: int) -> int:
    """The column of retrieved entry ``r`` in the candidate layout."""
    return 1 + r


def cluster_means(actions: np.ndarray, weights: np.ndarray, accepted: np.ndarray,
                  cluster: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each CWS cluster's weighted mean action ``[n,k,3]`` and whether it exists ``[n,k]`` (the
    fusion's rule: members of zero total weight count equally)."""
    k = cluster.shape[1]
    member = accepted[:, :, None] & (cluster[:, :, None] == np.arange(k)[None, None, :])  # [n,r,c]
    w = weights[:, :, None] * member
    total = w.sum(axis=1)  # [n,c]
    w = np.where(total[:, None, :] > 0, w, member.astype(np.float64))
    norm = w.sum(axis=1)
    means = np.einsum("nrc,nrj->ncj", w, actions) / np.maximum(norm, 1e-300)[..., None]
    return means, member.any(axis=1)


def verify(obs: Observation, rows: np.ndarray, proposal: np.ndarray, nominal: np.ndarray, actions: np.ndarray,
           weights: np.ndarray, accepted: np.ndarray, cluster: np.ndarray, config: VerifyConfig, v_max: float,
           world: WorldConfig | None = None, events: EventConfig | None = None) -> Verification:
    """Check the engaged ``rows`` of a decision (a validated ``obs``; ``proposal`` / ``nominal`` [n,3]
    commands, ``actions`` [n,k,3], ``weights`` / ``accepted`` / ``cluster`` [n,k] of the retrieval)."""
    n, k = accepted.shape
    every = n == obs.batch_size and bool((rows == np.arange(n)).all())
    sub = obs if every else Observation(obs.events[rows], obs.mask[rows], obs.ego_velocity[rows], obs.goal_delta[rows])
    scene = scene_from_events(sub, world, events)
    v_lim = min(float(v_max), scene.v_max)
    means, formed = cluster_means(actions, weights, accepted, cluster)
    cmds = np.concatenate([proposal[:, None], nominal[:, None] + actions, nominal[:, None] + means,
                           nominal[:, None], np.zeros((n, 1, 3))], axis=1)
    cmds = speed_clip(cmds, v_lim)
    cmds[:, 0] = proposal
    valid = np.concatenate([np.ones((n, 1), bool), accepted, formed, np.ones((n, 2), bool)], axis=1)
    planner = config.planner
    pred = predict(scene, cmds, planner, v_max, bodies=True)
    safety, cost = score(scene, pred, cmds, nominal, planner)
    safety = np.where(valid, safety, np.inf)
    cost = np.where(valid, cost, np.inf)
    clear = pred.min_clearance
    time, body = pred.contact()

    contact = clear < 0.0
    free = valid & ~contact
    eligible = valid & (free | ~free.any(axis=1, keepdims=True))
    s_min = np.where(eligible, safety, np.inf).min(axis=1, keepdims=True)
    acceptable = eligible & (safety <= s_min + config.slack)
    retrieved = np.zeros(cmds.shape[1], bool)
    retrieved[:2 * k + 1] = True
    pick_retrieved = np.where(acceptable & retrieved, cost, np.inf)
    pick_any = np.where(acceptable, cost, np.inf)
    flown = np.where(np.isfinite(pick_retrieved.min(axis=1)), pick_retrieved.argmin(axis=1), pick_any.argmin(axis=1))
    flown = np.where(acceptable[:, 0], PROPOSAL, flown)
    command = cmds[np.arange(n), flown]
    scored = valid.sum(axis=1)

    searched = ~(free & retrieved).any(axis=1) & ~acceptable[:, 0] if config.search else np.zeros(n, bool)
    if searched.any():
        s = np.nonzero(searched)[0]
        wide_scene = scene_from_events(Observation(sub.events[s], sub.mask[s], sub.ego_velocity[s],
                                                   sub.goal_delta[s]), world, events)
        wide = search_candidates(wide_scene, planner, _pattern(planner), v_lim)
        wide_pred = predict(wide_scene, wide, planner, v_max)
        _, wide_cost = score(wide_scene, wide_pred, wide, wide[:, 0], planner)
        wide_free = wide_pred.min_clearance >= 0.0
        wide_cost = np.where(wide_free | ~wide_free.any(axis=1, keepdims=True), wide_cost, np.inf)
        # the search's command flies unless it makes contact where a local candidate (nominal, brake) does not
        use = wide_free.any(axis=1) | ~free[s].any(axis=1)
        command[s[use]] = wide[np.arange(len(s)), wide_cost.argmin(axis=1)][use]
        flown[s[use]] = SEARCHED
        scored = scored + np.where(searched, wide.shape[1], 0)
    body = np.where(valid, body, BODY_NONE)
    met = sub.events[np.arange(n)[:, None], np.maximum(body, 0)]  # [n,C,13] the event row each candidate meets
    rel = met[..., 1:4]
    kind = np.where(body >= 0, met[..., 0].astype(np.int64), body)
    rng = np.where(body >= 0, np.sqrt(np.einsum("ncj,ncj->nc", rel, rel)), np.nan)
    rng = np.where(body == BODY_GROUND, scene.ego_z[:, None], rng)
    if scene.ceiling is not None:
        rng = np.where(body == BODY_CEILING, scene.ceiling - scene.ego_z[:, None], rng)
    return Verification(cmds, valid, safety, cost, clear, time, body, kind, rng, flown, command, contact[:, 0],
                        searched, scored)


#: What a forecast's contact is called in an explanation, by type code.
BODY_NAMES = {DRONE: "drone", BIRD: "bird", STATIC: "static obstacle", BODY_GROUND: "ground",
              BODY_CEILING: "ceiling"}


def passed_over(ver: Verification, j: int, c: int) -> str | None:
    """Why candidate ``c`` of row ``j`` did not fly, in words (None: it flew, or it is no candidate)."""
    if not ver.valid[j, c] or ver.flown[j] == c:
        return None
    if np.isfinite(ver.contact_time[j, c]):
        return (f"contact with the {BODY_NAMES.get(int(ver.contact_kind[j, c]), 'body')} at "
                f"{ver.contact_range[j, c]:.1f} m in {ver.contact_time[j, c]:.2f} s")
    return (f"predicted clearance {ver.min_clearance[j, c]:.2f} m, safety cost {ver.safety[j, c]:.1f}, "
            f"cost {ver.cost[j, c]:.1f}: another candidate was safer or cheaper")


@lru_cache(maxsize=8)
def _pattern(planner: OracleConfig) -> np.ndarray:
    """The search's direction pattern, made once per planner config."""
    return direction_pattern(planner)


def finite_or_none(x: float) -> float | None:
    """``x`` as a float, None where it is not finite (traces are plain JSON)."""
    return float(x) if np.isfinite(x) else None


def verification_trace(ver: Verification, j: int) -> dict:
    """Row ``j``'s check as a trace: what flew and why, and every candidate's forecast."""
    k = (ver.commands.shape[1] - 3) // 2
    kind, slot = layout(k)
    flown = int(ver.flown[j])
    cands = []
    for c in np.nonzero(ver.valid[j])[0]:
        hit = np.isfinite(ver.contact_time[j, c])
        cands.append({
            "kind": KIND_NAMES[kind[c]], "slot": int(slot[c]), "command": ver.commands[j, c].tolist(),
            "predicted_min_clearance": finite_or_none(ver.min_clearance[j, c]),
            "predicted_contact_s": float(ver.contact_time[j, c]) if hit else None,
            "predicted_contact_with": BODY_NAMES.get(int(ver.contact_kind[j, c]), "body") if hit else None,
            "safety_cost": finite_or_none(ver.safety[j, c]), "cost": finite_or_none(ver.cost[j, c]),
            "flown": bool(c == flown), "passed_over": passed_over(ver, j, int(c)),
        })
    return {
        "unsafe_proposal": bool(ver.unsafe_proposal[j]), "overridden": bool(ver.overridden[j]),
        "searched": bool(ver.searched[j]),
        "flown": "search" if flown == SEARCHED else KIND_NAMES[kind[flown]],
        "flown_slot": None if flown == SEARCHED else int(slot[flown]),
        "candidates_scored": int(ver.scored[j]), "command": ver.command[j].tolist(), "candidates": cands,
    }
