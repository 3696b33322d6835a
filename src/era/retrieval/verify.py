"""Verified retrieval: ERA's candidates checked against the event list's forecast before one flies.

After fusion, each engaged row's candidates are predicted over the planner's horizon on the event
list alone (:func:`era.forecast.kernels.forecast_events`) and scored with the planner's cost:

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
   command, or its cheapest when none is). With ``search_trigger="warning"`` the search also runs
   when no retrieved candidate is predicted to keep out of warning range, and its command then
   replaces the one rules 2 and 4 chose only where its safety cost is lower by more than ``slack``.
4. Otherwise the cheapest acceptable retrieved candidate flies, or, if none is acceptable, the
   cheapest acceptable of the nominal and the brake.

So a candidate predicted to make contact never flies while one predicted contact-free exists. One
compiled pass builds every row's candidates, forecasts them (:func:`era.forecast.kernels.forecast_events`'s
arithmetic) and applies the rule, the same numbers as the rule written in NumPy on
:func:`era.forecast.predict.predict` (a test compares them); the wide search runs on the rows
that need it only.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

from era.codes import BIRD, DRONE, STATIC
from era.forecast.config import SearchConfig
from era.forecast.kernels import compiled_inputs, forecast_events, forecast_rows, observation_arrays
from era.forecast.predict import BODY_CEILING, BODY_GROUND
from era.forecast.scene import world_terms
from era.forecast.search import direction_pattern, search_candidates, seeded_candidates
from era.retrieval.config import VerifyConfig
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
    contact_body: np.ndarray  # [n,C] the event row met (predict.BODY_* for planes and none)
    contact_kind: np.ndarray  # [n,C] its type code (predict.BODY_* for planes and none)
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


def verify(obs: Observation, rows: np.ndarray, proposal: np.ndarray, nominal: np.ndarray, actions: np.ndarray,
           weights: np.ndarray, accepted: np.ndarray, cluster: np.ndarray, config: VerifyConfig, v_max: float,
           world: WorldConfig | None = None, events: EventConfig | None = None,
           motion: np.ndarray | None = None) -> Verification:
    """Check the engaged ``rows`` of a decision (a validated ``obs``; ``proposal`` / ``nominal`` [n,3]
    commands, ``actions`` [n,k,3], ``weights`` / ``accepted`` / ``cluster`` [n,k] of the retrieval;
    ``motion``: each event row's motion model, :func:`~era.forecast.kernels.forecast_events`')."""
    k = accepted.shape[1]
    world = world_terms(world, events)[0]
    v_lim = min(float(v_max), float(world.v_max))
    planner = config.planner
    rows, world_args = compiled_inputs(obs, rows, planner, v_max, world, events, motion=motion)
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731 - the kernel's dtypes
    warning = config.search and config.search_trigger == "warning"
    (cmds, valid, safety, cost, clear, time, body, kind, rng, flown, command, contact0, searched, warned, free_any,
     scored) = _verify_rows(*observation_arrays(obs), rows, f64(proposal), f64(nominal), f64(actions), f64(weights),
                            np.ascontiguousarray(accepted, dtype=np.bool_), np.ascontiguousarray(cluster, dtype=np.int64),
                            v_lim, float(config.slack), bool(config.search), warning, float(world.warning_distance),
                            0.0 if world.ceiling is None else float(world.ceiling), *world_args)
    if config.search and searched.any():
        s = np.flatnonzero(searched)
        if config.search_candidates == "seeded":  # around the retrieved candidates of least safety cost
            retrieved = np.where(valid[s, :2 * k + 1], safety[s, :2 * k + 1], np.inf)
            best = np.argsort(retrieved, axis=1, kind="stable")[:, :config.seeds]
            seeds = cmds[s[:, None], best]
            wide = seeded_candidates(obs.goal_delta[rows[s]], obs.ego_velocity[rows[s]], seeds, planner, v_lim)
        else:
            wide = search_candidates(obs.goal_delta[rows[s]], obs.ego_velocity[rows[s]], planner, _pattern(planner),
                                     v_lim)
        wide_fc = forecast_events(obs, rows[s], wide, wide[:, 0], planner, v_max, world, events, motion=motion)
        _take_wide(s, wide, wide_fc.cost, wide_fc.safety, wide_fc.min_clearance, free_any, warned, safety,
                   float(config.slack), command, flown, scored)
    return Verification(cmds, valid, safety, cost, clear, time, body, kind, rng, flown, command, contact0,
                        searched, scored)


@numba.njit(cache=True, nogil=True)
def _verify_rows(events, mask, ego_vel, goal_delta, rows, proposal, nominal, actions, weights, accepted, cluster,
                 v_lim, slack, search, warning, warning_distance, ceiling, radius_of, lo_of, hi_of, ks, t, ramp_max,
                 w_step, terms, v_reach, has_ceiling, motion, has_motion):  # pragma: no cover - compiled
    """:func:`verify`'s candidates, their forecast and the rule, row by row in one compiled pass (the
    wide search aside: which rows it runs on, ``searched``, and ``warned``, those where it runs with
    ``warning`` because no retrieved candidate keeps out of ``warning_distance`` alone). Cluster means are
    the fusion's (members of zero total weight count equally), summed over the members in turn; the speed
    clip is ``speed_clip``'s, its norm summed as ``einsum`` adds it."""
    n, k = accepted.shape
    C = 2 * k + 3
    cmds = np.empty((n, C, 3))
    valid = np.zeros((n, C), np.bool_)
    for r in range(n):
        for j in range(3):
            cmds[r, 0, j] = proposal[r, j]
        valid[r, 0] = True
        for i in range(k):
            for j in range(3):
                cmds[r, 1 + i, j] = nominal[r, j] + actions[r, i, j]
            valid[r, 1 + i] = accepted[r, i]
        for c in range(k):  # each CWS cluster's weighted mean (members of zero total weight count equally)
            total = 0.0
            formed = False
            for i in range(k):
                member = accepted[r, i] and cluster[r, i] == c
                total += weights[r, i] * (1.0 if member else 0.0)
                formed = formed or member
            norm = 0.0
            mean0, mean1, mean2 = 0.0, 0.0, 0.0
            for i in range(k):
                member = accepted[r, i] and cluster[r, i] == c
                w = weights[r, i] * (1.0 if member else 0.0) if total > 0 else (1.0 if member else 0.0)
                norm += w
                mean0 += w * actions[r, i, 0]
                mean1 += w * actions[r, i, 1]
                mean2 += w * actions[r, i, 2]
            den = max(norm, 1e-300)
            cmds[r, 1 + k + c, 0] = nominal[r, 0] + mean0 / den
            cmds[r, 1 + k + c, 1] = nominal[r, 1] + mean1 / den
            cmds[r, 1 + k + c, 2] = nominal[r, 2] + mean2 / den
            valid[r, 1 + k + c] = formed
        for j in range(3):
            cmds[r, 2 * k + 1, j] = nominal[r, j]
            cmds[r, 2 * k + 2, j] = 0.0
        valid[r, 2 * k + 1] = True
        valid[r, 2 * k + 2] = True
        for c in range(1, C):  # speed_clip, every candidate but the proposal
            x, y, z = cmds[r, c, 0], cmds[r, c, 1], cmds[r, c, 2]
            scale = min(1.0, v_lim / max(np.sqrt(x * x + z * z + y * y), 1e-12))
            cmds[r, c, 0], cmds[r, c, 1], cmds[r, c, 2] = x * scale, y * scale, z * scale
    safety, cost, clear, c_time, c_body, _, ego_z = forecast_rows(
        events, mask, ego_vel, goal_delta, rows, cmds, nominal, np.zeros((n, 3)), radius_of, lo_of, hi_of, ks, t,
        ramp_max, w_step, terms, v_reach, has_ceiling, motion, has_motion)
    flown = np.zeros(n, np.int64)
    command = np.empty((n, 3))
    contact0 = np.empty(n, np.bool_)
    searched = np.zeros(n, np.bool_)
    warned = np.zeros(n, np.bool_)
    free_any = np.zeros(n, np.bool_)
    scored = np.zeros(n, np.int64)
    kind = np.empty((n, C), np.int64)
    rng = np.empty((n, C))
    for r in range(n):
        free_retrieved = False
        for c in range(C):
            if not valid[r, c]:
                safety[r, c] = np.inf
                cost[r, c] = np.inf
                c_body[r, c] = -3
            if valid[r, c] and clear[r, c] >= 0.0:
                free_any[r] = True
                free_retrieved = free_retrieved or c < 2 * k + 1
        # eligible: contact-free, or every candidate makes contact; acceptable: within slack of the safest
        s_min = np.inf
        for c in range(C):
            if valid[r, c] and (clear[r, c] >= 0.0 or not free_any[r]) and safety[r, c] < s_min:
                s_min = safety[r, c]
        bound = s_min + slack
        best_ret, best_any = np.inf, np.inf
        pick_ret, pick_any = 0, 0
        for c in range(C):
            if valid[r, c] and (clear[r, c] >= 0.0 or not free_any[r]) and safety[r, c] <= bound:
                if c < 2 * k + 1 and cost[r, c] < best_ret:
                    best_ret, pick_ret = cost[r, c], c
                if cost[r, c] < best_any:
                    best_any, pick_any = cost[r, c], c
        first_ok = (clear[r, 0] >= 0.0 or not free_any[r]) and safety[r, 0] <= bound
        f = 0 if first_ok else (pick_ret if np.isfinite(best_ret) else pick_any)
        flown[r] = f
        for j in range(3):
            command[r, j] = cmds[r, f, j]
        contact0[r] = clear[r, 0] < 0.0
        searched[r] = search and not free_retrieved and not first_ok
        keeps_out = False
        for c in range(2 * k + 1):
            scored[r] += valid[r, c]
            keeps_out = keeps_out or (valid[r, c] and clear[r, c] >= warning_distance)
        scored[r] += valid[r, 2 * k + 1] + valid[r, 2 * k + 2]
        warned[r] = warning and not keeps_out and not searched[r]
        searched[r] = searched[r] or warned[r]
        b = rows[r]
        for c in range(C):  # what each candidate meets first: its type code and its distance now
            m = c_body[r, c]
            if m >= 0:
                kind[r, c] = int(events[b, m, 0])
                x, y, z = events[b, m, 1], events[b, m, 2], events[b, m, 3]
                rng[r, c] = np.sqrt(x * x + z * z + y * y)
            else:
                kind[r, c] = m
                rng[r, c] = ego_z[r] if m == -1 else (ceiling - ego_z[r] if m == -2 and has_ceiling else np.nan)
    return (cmds, valid, safety, cost, clear, c_time, c_body, kind, rng, flown, command, contact0, searched, warned,
            free_any, scored)


@numba.njit(cache=True, nogil=True)
def _take_wide(s, wide, cost, safety, clear, free_any, warned, local_safety, slack, command, flown,
               scored):  # pragma: no cover - compiled
    """The wide search's choice on the searched rows ``s`` (its commands ``wide`` [m,W,3], their forecast
    ``cost`` / ``safety`` / ``clear`` [m,W]), written into ``command``, ``flown`` and ``scored`` in place: each
    row's cheapest contact-free command (its cheapest when none is; ties: the first), flown unless it makes
    contact where a local candidate does not (``free_any``) or, searched on ``warned`` alone, unless its safety
    cost is lower than the chosen candidate's (``local_safety``) by more than ``slack``."""
    m, W = cost.shape
    for i in range(m):
        r = s[i]
        wide_free = False
        for c in range(W):
            wide_free = wide_free or clear[i, c] >= 0.0
        best, low = 0, np.inf
        for c in range(W):
            if (clear[i, c] >= 0.0 or not wide_free) and cost[i, c] < low:
                best, low = c, cost[i, c]
        use = wide_free or not free_any[r]
        use = use and (not warned[r] or safety[i, best] < local_safety[r, flown[r]] - slack)
        if use:
            for j in range(3):
                command[r, j] = wide[i, best, j]
            flown[r] = SEARCHED
        scored[r] += W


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
def _pattern(planner: SearchConfig) -> np.ndarray:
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
