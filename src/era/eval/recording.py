"""Flight recordings: everything one episode did, step by step, as one columnar file.

``era bench --record``, ``era explain`` and ``era replay`` write one recording per episode: a
versioned, hashed ``.npz`` (:func:`era.artifacts.io.save_arrays`, kind ``era-recording``), refused when
truncated, edited or of another kind like every ERA file. ``era replay`` turns recordings into
a page. Shapes: T steps, T+1 states (state 0 is the reset, state t+1 follows step t), M world
intruder slots, k retrieved candidates per decision (0 for controllers without retrieval),
E events in all, N stored scenes. Positions in m, velocities in m/s, float32.

Flight::

    ego_pos         [T+1,3]   f32   ego centre at every state
    ego_vel         [T+1,3]   f32   actual ego velocity
    command         [T,3]     f32   executed velocity command of step t
    nominal         [T,3]     f32   nominal velocity toward the goal (docs/definitions.md)
    residual        [T,3]     f32   the controller's residual (ERA: the fused action; others:
                                    command − nominal, see meta ``residual``)
    outcome         [T]       i8    0 safe, 1 warning, 2 collision after step t
    min_surface     [T]       f32   min surface distance after step t (inf: nothing near)
    decision_s      [T]       f32   controller wall time of decision t (s)
    intr_pos        [T+1,M,3] f32   every intruder slot's centre (the world's slots)
    intr_type       [T+1,M]   i8    type code (0 drone, 1 bird, 2 static)
    intr_radius     [T+1,M]   f32   true radius (m)
    active          [T+1,M]   bool  the slot holds an intruder
    event_offsets   [T+1]     i64   events[event_offsets[t]:event_offsets[t+1]] is E_t
    events          [E,7]     f32   type, Δp, Δv of every event the controller saw (planes too)

Decision trace (ERA; other controllers leave the candidate columns empty, k = 0)::

    retrieved       [T]       bool  the decision retrieved (a non-empty event list)
    forced_nearest  [T]       bool  every candidate raised the energy: the nearest alone was used
    coverage_fallback [T]     bool  the coverage fallback flew (VPF or brake): no retrieved entry was used
    chosen_cluster  [T]       i16   the CWS cluster used (-1: none, or CWS off)
    latent_energy   [T]       f32   ‖z‖² (nan: no retrieval)
    confidence      [T]       f32   the controller's confidence where it reports one (nan: none)
    failsafe        [T]       i8    index into meta ``failsafe_flags`` when a Failsafe acted (-1: no)
    cand_index      [T,k]     i32   bank row (-1: no candidate)
    cand_source     [T,k]     i8    provenance: 0 expert, 1 online
    cand_episode    [T,k]     i32   provenance: episode of the entry
    cand_step       [T,k]     i32   provenance: step of the entry
    cand_distance   [T,k]     f32   squared latent distance
    cand_reliability[T,k]     f32   ρ
    cand_weight     [T,k]     f32   retrieval softmax over the top k (before the filter)
    cand_used_weight[T,k]     f32   weight renormalised over the used candidates (the chosen
                                    cluster's accepted members; the nearest when forced):
                                    each retrieving step sums to 1, residual = Σ w·action
    cand_delta_v    [T,k]     f32   ΔV = ‖Ψz + Γa‖² − ‖z‖²
    cand_accepted   [T,k]     bool  passed the stability filter
    cand_used       [T,k]     bool  shaped the fused action
    cand_cluster    [T,k]     i8    CWS cluster (-1: rejected, or CWS off)
    cand_action     [T,k,3]   f32   the entry's residual action
    cand_scene      [T,k]     i32   row of the entry's stored scene below (-1: not available)

The forecast's check (only when some decision was verified; older recordings lack these)::

    verify_flown    [T]       i8    what flew: 0 proposal, 1 an entry, 2 a cluster, 3 nominal, 4 brake,
                                    -1 the wide search (-2: not verified)
    verify_unsafe   [T]       bool  the proposal was predicted to make contact
    cand_verified   [T,k]     bool  the entry's action was checked (an accepted entry)
    cand_flown      [T,k]     bool  the entry's own action flew
    cand_clearance  [T,k]     f32   its smallest predicted clearance over the horizon (m)
    cand_contact_s  [T,k]     f32   its first predicted contact (s; nan: none)
    cand_contact_range [T,k]  f32   the body met's centre distance now (m; the altitude for the ground)
    cand_contact_code [T,k]   i8    the body met: its type code, -1 ground, -2 ceiling (-3: none)

The world model's belief (only when some step's trace holds one, ``trace["world_model"]``: the tracked
controllers, :meth:`era.forecast.world_model.Belief.describe`; B believed bodies in all, P path times)::

    belief_offsets  [T+1]     i64   rows belief_offsets[t]:belief_offsets[t+1] are step t's bodies, nearest first
    belief_type     [B]       i8    type code (0 drone, 1 bird, 2 static)
    belief_rel_pos  [B,3]     f32   believed position relative to the ego at state t (m)
    belief_rel_vel  [B,3]     f32   believed velocity relative to the ego (m/s)
    belief_track    [B]       i16   the tracker's slot (-1: untracked, or no tracker)
    belief_coasting [B]       bool  the track coasts (not seen this step)
    belief_model    [B]       i8    motion model, index into meta ``belief_models`` (era.forecast.config.MODELS)
    belief_terms    [B,2]     f32   the model's terms: sway (Hz, amplitude m), turn (rate deg/s, accel m/s²);
                                    nan for cv
    belief_radius   [B]       f32   uncertainty radius now (m)
    belief_growth   [B]       f32   its growth (m/s)
    belief_path     [B,P,3]   f32   forecast position at meta ``belief_times`` (s), relative to the ego at state t
    belief_path_radius [B,P]  f32   the uncertainty radius there (m)

Stored scenes (one per distinct retrieved entry; see :mod:`era.retrieval.scenes` for where they come from)::

    scene_source, scene_episode, scene_step  [N]  i8/i32/i32  provenance
    scene_found     [N]       bool  the scene was available
    scene_offsets   [N+1]     i64   scene_events[scene_offsets[i]:scene_offsets[i+1]]
    scene_events    [E',7]    f32   type, Δp, Δv of the stored list
    scene_context   [N,6]     f32   its ego velocity and goal offset

The header's ``meta`` holds the episode's identity and world: method, label, block, index,
seed, start, goal, reached, steps, dt, ego_radius, warning_distance, goal_radius, ground,
ceiling, intruder_radius (by type), checkpoint, the era version, and with a belief ``belief_times``
(era.forecast.world_model.PATH_TIMES) and ``belief_models``. The file is deflated: 0.35 to
0.46 MB per 1,000 steps of an ERA episode in the benchmark world's 25 slots, 0.23 to 0.25 MB for a
controller without a decision trace (raw arrays: 1.0 and 0.67 MB); a belief adds about 75 bytes per
believed body (0.48 MB per 1,000 steps of the planner, 6.4 bodies a step; about 0.9 MB per 1,000 steps of
the deployed ERA, its belief included).

The columns of a flight recording (:mod:`era.eval.recording`), built from one episode's steps:
its event lists, its decision traces and the stored scenes of the entries it retrieved.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from era import __version__
from era.artifacts.io import HEADER, load_arrays, save_arrays
from era.codes import INTRUDER_TYPES
from era.controllers.base import Controller
from era.errors import DataFormatError, InputError
from era.forecast.config import MODELS
from era.world.actions import nominal_velocity
from era.world.config import NominalConfig, WorldConfig
from era.world.events import REL_POS, REL_VEL, TYPE
from era.world.rollout import EpisodeRecord, run_episode

# -- the columns of a recording, built from one episode's steps: its event lists, traces and stored scenes ----

#: What a Failsafe acted on, by the index the ``failsafe`` column holds (meta ``failsafe_flags``).
FAILSAFE_FLAGS = ("invalid", "stale", "error", "bad_command")

CANDIDATE_COLUMNS = {  # trace key -> (column, dtype, missing value)
    "index": ("cand_index", np.int32, -1), "source": ("cand_source", np.int8, -1),
    "episode": ("cand_episode", np.int32, -1), "step": ("cand_step", np.int32, -1),
    "distance": ("cand_distance", np.float32, np.nan), "reliability": ("cand_reliability", np.float32, np.nan),
    "weight": ("cand_weight", np.float32, 0.0), "used_weight": ("cand_used_weight", np.float32, 0.0),
    "delta_v": ("cand_delta_v", np.float32, np.nan), "accepted": ("cand_accepted", bool, False),
    "used": ("cand_used", bool, False), "cluster": ("cand_cluster", np.int8, -1),
}
#: The verified ERA's candidate columns (trace key -> column, dtype, missing), kept only when some
#: decision was verified: recordings made before or without the check have none of them.
VERIFY_COLUMNS = {
    "verified": ("cand_verified", bool, False), "flown": ("cand_flown", bool, False),
    "predicted_min_clearance": ("cand_clearance", np.float32, np.nan),
    "predicted_contact_s": ("cand_contact_s", np.float32, np.nan),
    "predicted_contact_range": ("cand_contact_range", np.float32, np.nan),
    "predicted_contact_code": ("cand_contact_code", np.int8, -3),
}
#: ``verify_flown``: what flew after the check, by code (-2: not verified).
VERIFY_FLOWN = {"proposal": 0, "entry": 1, "cluster": 2, "nominal": 3, "brake": 4, "search": -1}

#: era.retrieval.bank.SOURCE_NAMES
_SOURCES = {"expert": 0, "online": 1, "online-self": 1, "online-teacher": 2, "online-oracle": 3, "verified": 4,
            "searched": 5}


def f32(a: Any) -> np.ndarray:
    """``a`` as a float32 array."""
    return np.asarray(a, dtype=np.float32)


def event_columns(observations: list) -> tuple[np.ndarray, np.ndarray]:
    """Every step's event list as offsets [T+1] and [E,7] rows (type, Δp, Δv)."""
    lists = [o.events[0][o.mask[0]] for o in observations]
    counts = np.array([len(e) for e in lists], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    ev = np.concatenate(lists) if lists and offsets[-1] else np.zeros((0, 13))
    cols = np.concatenate([ev[:, TYPE : TYPE + 1], ev[:, REL_POS], ev[:, REL_VEL]], axis=1)
    return offsets, f32(cols)


def candidates(trace: dict) -> list[dict]:
    """A trace's retrieved candidates (ERA's list; anything else, e.g. a count, is none)."""
    c = trace.get("candidates")
    return [x for x in c if isinstance(x, dict)] if isinstance(c, list) else []


def trace_columns(traces: list[dict], T: int, k: int) -> dict[str, np.ndarray]:
    """The decision-trace columns of ``T`` steps with up to ``k`` candidates each."""
    out: dict[str, np.ndarray] = {col: np.full((T, k), miss, dtype=dt) for col, dt, miss in CANDIDATE_COLUMNS.values()}
    out["cand_action"] = np.zeros((T, k, 3), np.float32)
    retrieved = np.zeros(T, bool)
    forced = np.zeros(T, bool)
    coverage = np.zeros(T, bool)
    chosen = np.full(T, -1, np.int16)
    energy = np.full(T, np.nan, np.float32)
    confidence = np.full(T, np.nan, np.float32)
    failsafe = np.full(T, -1, np.int8)
    verified = any(isinstance(tr.get("verification"), dict) for tr in traces)
    columns = {**CANDIDATE_COLUMNS, **(VERIFY_COLUMNS if verified else {})}
    if verified:
        out.update({col: np.full((T, k), miss, dtype=dt) for col, dt, miss in VERIFY_COLUMNS.values()})
        out["verify_flown"] = np.full(T, -2, np.int8)
        out["verify_unsafe"] = np.zeros(T, bool)
    for t, tr in enumerate(traces):  # a Python loop over the recorded steps (not a flight path)
        flag = tr.get("failsafe")
        if flag in FAILSAFE_FLAGS:
            failsafe[t] = FAILSAFE_FLAGS.index(flag)
        c = tr.get("confidence")
        if isinstance(c, (int, float)) and not isinstance(c, bool):
            confidence[t] = c
        cands = candidates(tr)
        if not tr.get("engaged") or not cands:
            continue
        retrieved[t] = True
        check = tr.get("verification")
        if verified and isinstance(check, dict):
            out["verify_flown"][t] = VERIFY_FLOWN.get(check.get("flown"), -2)
            out["verify_unsafe"][t] = bool(check.get("unsafe_proposal"))
        forced[t] = bool(tr.get("forced_nearest"))
        coverage[t] = tr.get("coverage_fallback_command") is not None
        ch = tr.get("chosen_cluster")
        chosen[t] = -1 if ch is None else int(ch)
        if tr.get("latent_energy") is not None:
            energy[t] = tr["latent_energy"]
        for r, cand in enumerate(cands[:k]):
            for key, (col, _, _) in columns.items():
                if cand.get(key) is not None:
                    v = cand[key]
                    out[col][t, r] = _SOURCES.get(v, -1) if key == "source" else v
            out["cand_action"][t, r] = cand.get("action", (0.0, 0.0, 0.0))
    out.update(retrieved=retrieved, forced_nearest=forced, coverage_fallback=coverage, chosen_cluster=chosen,
               latent_energy=energy,
               confidence=confidence, failsafe=failsafe)
    return out


def scene_columns(cols: dict[str, np.ndarray], scenes: Any) -> dict[str, np.ndarray]:
    """The stored scene of every distinct retrieved entry, and ``cand_scene`` pointing at them."""
    valid = cols["cand_index"] >= 0
    keys = np.stack([cols["cand_source"], cols["cand_episode"], cols["cand_step"]], axis=-1)[valid].astype(np.int64)
    uniq, inverse = (np.unique(keys, axis=0, return_inverse=True) if len(keys)
                     else (np.zeros((0, 3), np.int64), np.zeros(0, np.int64)))
    found = np.zeros(len(uniq), bool)
    lists, ctx = [], np.zeros((len(uniq), 6), np.float32)
    for i, (s, e, t) in enumerate(uniq.tolist()):
        sc = scenes.scene(s, e, t) if scenes is not None else None
        if sc is not None:
            found[i] = True
            lists.append(np.asarray(sc["events"], np.float32).reshape(-1, 7))
            ctx[i] = sc["context"]
        else:
            lists.append(np.zeros((0, 7), np.float32))
    counts = np.array([len(x) for x in lists], dtype=np.int64)
    row = np.full(valid.shape, -1, np.int32)
    row[valid] = np.where(found[inverse.reshape(-1)], inverse.reshape(-1), -1) if len(keys) else row[valid]
    return {
        "cand_scene": row, "scene_source": uniq[:, 0].astype(np.int8), "scene_episode": uniq[:, 1].astype(np.int32),
        "scene_step": uniq[:, 2].astype(np.int32), "scene_found": found,
        "scene_offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        "scene_events": np.concatenate(lists) if lists else np.zeros((0, 7), np.float32), "scene_context": ctx,
    }


#: The world model's belief columns (:func:`belief_columns`) with their dtype and per-body shape (P: the
#: path times), kept only when some step's trace holds ``world_model``: recordings of other controllers,
#: and of versions before 3, have none of them.
BELIEF_SPEC = {
    "belief_type": (np.int8, ()), "belief_rel_pos": (np.float32, (3,)), "belief_rel_vel": (np.float32, (3,)),
    "belief_track": (np.int16, ()), "belief_coasting": (bool, ()), "belief_model": (np.int8, ()),
    "belief_terms": (np.float32, (2,)), "belief_radius": (np.float32, ()), "belief_growth": (np.float32, ()),
    "belief_path": (np.float32, ("P", 3)), "belief_path_radius": (np.float32, ("P",)),
}
BELIEF_COLUMNS = ("belief_offsets", *BELIEF_SPEC)
#: ``belief_terms`` by model: the trace keys of its two terms (cv has none: nan).
BELIEF_TERMS = {"sway": ("sway_hz", "sway_amplitude"), "turn": ("turn_rate_deg", "accel"),
                "pursuit": ("pursuit_rate_deg", "speed")}
#: A believed body is matched to a true slot within its uncertainty radius plus this (m): see
#: :meth:`Recording.believed_slots`.
MATCH_SLACK = 1.0
#: A slot whose intruder moves faster than this in one step (m/s) was recycled, respawned elsewhere (every
#: spawner's intruders fly below 12 m/s): the true path a believed body flew ends there.
RESPAWN_SPEED = 30.0


def path_times() -> list[float]:
    """The times ahead (s) of a belief's forecast path (era.forecast.world_model.PATH_TIMES), imported
    here only when a belief is recorded: reading and drawing recordings needs no forecast kernel."""
    from era.forecast.world_model import PATH_TIMES

    return PATH_TIMES.tolist()


def _shape(shape: tuple, n: int) -> tuple[int, ...]:
    """A belief column's per-body shape with the path times ``P`` as ``n``."""
    return tuple(n if d == "P" else d for d in shape)


def _belief_row(w: dict, n: int) -> dict[str, Any]:
    """One believed body of a trace (``Belief.describe``'s dict) as the belief columns' values."""
    if w.get("type") not in INTRUDER_TYPES:
        raise InputError(f"trace world_model: type {w.get('type')!r} is not one of {sorted(INTRUDER_TYPES)}")
    if w.get("model") not in MODELS:
        raise InputError(f"trace world_model: model {w.get('model')!r} is not one of {list(MODELS)}")
    path, radius = np.asarray(w.get("path"), np.float64), np.asarray(w.get("path_radius"), np.float64)
    if path.shape != (n, 3) or radius.shape != (n,):
        raise InputError(f"trace world_model: path {list(path.shape)} and path_radius {list(radius.shape)} are not "
                         f"[{n},3] and [{n}] (era.forecast.world_model.PATH_TIMES)")
    track = w.get("track")
    return {"belief_type": INTRUDER_TYPES[w["type"]], "belief_rel_pos": w["rel_pos"], "belief_rel_vel": w["rel_vel"],
            "belief_track": -1 if track is None else int(track), "belief_coasting": bool(w.get("coasting")),
            "belief_model": MODELS.index(w["model"]),
            "belief_terms": [w.get(key, np.nan) for key in BELIEF_TERMS.get(w["model"], ())] or [np.nan, np.nan],
            "belief_radius": w.get("radius", 0.0), "belief_growth": w.get("growth", 0.0), "belief_path": path,
            "belief_path_radius": radius}


def belief_columns(traces: list[dict]) -> dict[str, np.ndarray]:
    """The belief columns of the module docstring from every step's ``trace["world_model"]`` (a step
    without one believes nothing); none at all when no trace holds one."""
    if not any("world_model" in tr for tr in traces):
        return {}
    n = len(path_times())
    lists = [tr.get("world_model") or [] for tr in traces]
    rows = [_belief_row(w, n) for ws in lists for w in ws]
    counts = np.array([len(ws) for ws in lists], dtype=np.int64)
    out = {"belief_offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)}
    for col, (dtype, shape) in BELIEF_SPEC.items():
        out[col] = np.asarray([row[col] for row in rows], dtype=dtype).reshape(len(rows), *_shape(shape, n))
    return out


def check_beliefs(arrays: dict[str, np.ndarray], meta: dict[str, Any], path: Any) -> None:
    """Refuse belief columns that do not fit together (DataFormatError naming the column): all or none,
    offsets over the steps, one row per believed body, paths at meta ``belief_times``."""
    if not any(c in arrays for c in BELIEF_COLUMNS):
        return
    missing = [c for c in BELIEF_COLUMNS if c not in arrays]
    if missing:
        raise DataFormatError(f"{path}: recording with belief columns but without {', '.join(missing)}")
    o, T = arrays["belief_offsets"], len(arrays["command"])
    if o.shape != (T + 1,) or o[0] != 0 or (np.diff(o) < 0).any():
        raise DataFormatError(f"{path}: belief_offsets is not {T + 1} non-decreasing offsets from 0")
    B, n, models = int(o[-1]), len(meta.get("belief_times") or ()), meta.get("belief_models") or ()
    for col, (_, shape) in BELIEF_SPEC.items():
        want = (B, *_shape(shape, n))
        if arrays[col].shape != want:
            raise DataFormatError(f"{path}: {col} has shape {list(arrays[col].shape)}, expected {list(want)} "
                                  f"(belief_offsets and meta belief_times)")
    if B and not (0 <= arrays["belief_model"].min() and arrays["belief_model"].max() < len(models)):
        raise DataFormatError(f"{path}: belief_model outside meta belief_models {list(models)}")


#: 3: the world model's belief columns (only where a controller kept one). 2: the stability filter's
#: forced nearest is the column ``forced_nearest`` (version 1 named it ``fallback``, and is still read).
KIND, VERSION = "era-recording", 3
#: The versions this ERA reads: versions 1 and 2 have no belief columns, and read as they are.
READS = (1, 2, 3)


@dataclass(frozen=True)
class Recording:
    """One recorded episode: the columns of the module docstring and its ``meta``."""

    arrays: dict[str, np.ndarray]
    meta: dict[str, Any]

    @property
    def steps(self) -> int:
        return int(len(self.arrays["command"]))

    @property
    def k(self) -> int:
        """Candidates per decision (0: no retrieval)."""
        return int(self.arrays["cand_index"].shape[1])

    @property
    def name(self) -> str:
        return str(self.meta.get("label") or self.meta.get("method") or "episode")

    def events_at(self, t: int) -> np.ndarray:
        """E_t as [n,7] (type, Δp, Δv)."""
        o = self.arrays["event_offsets"]
        return self.arrays["events"][o[t] : o[t + 1]]

    def scene(self, i: int) -> np.ndarray:
        """Stored scene ``i`` as [n,7]."""
        o = self.arrays["scene_offsets"]
        return self.arrays["scene_events"][o[i] : o[i + 1]]

    @property
    def has_beliefs(self) -> bool:
        """The recording keeps a world model's belief (the belief columns)."""
        return "belief_offsets" in self.arrays

    def beliefs_at(self, t: int) -> list[dict[str, Any]]:
        """Step ``t``'s believed bodies as its trace kept them (``Belief.describe``; float32), nearest
        first; empty without a belief."""
        if not self.has_beliefs:
            return []
        a, o = self.arrays, self.arrays["belief_offsets"]
        types = {code: name for name, code in INTRUDER_TYPES.items()}
        out = []
        for i in range(int(o[t]), int(o[t + 1])):
            model = self.meta["belief_models"][int(a["belief_model"][i])]
            row = {"type": types[int(a["belief_type"][i])], "rel_pos": a["belief_rel_pos"][i].tolist(),
                   "rel_vel": a["belief_rel_vel"][i].tolist(),
                   "track": None if a["belief_track"][i] < 0 else int(a["belief_track"][i]),
                   "coasting": bool(a["belief_coasting"][i]), "model": model,
                   "radius": float(a["belief_radius"][i]), "growth": float(a["belief_growth"][i])}
            row.update(zip(BELIEF_TERMS.get(model, ()), a["belief_terms"][i].tolist()))
            row.update(path=a["belief_path"][i].tolist(), path_radius=a["belief_path_radius"][i].tolist())
            out.append(row)
        return out

    def believed_slots(self, slack: float = MATCH_SLACK) -> np.ndarray:
        """For every believed body [B], the world slot it believed (-1: none): the active slot of its type
        whose true centre at state t is nearest to ``ego_pos[t] + rel_pos``, if within the body's uncertainty
        radius plus ``slack`` m (a coasting track whose body has gone is matched to nothing)."""
        a = self.arrays
        if not self.has_beliefs:
            return np.zeros(0, np.int32)
        o = a["belief_offsets"]
        t = np.repeat(np.arange(len(o) - 1), np.diff(o))
        where = a["ego_pos"][t] + a["belief_rel_pos"]
        ok = a["active"][t] & (a["intr_type"][t] == a["belief_type"][:, None])
        dist = np.where(ok, np.linalg.norm(a["intr_pos"][t] - where[:, None], axis=-1), np.inf)
        if not dist.size:
            return np.full(len(t), -1, np.int32)
        j = dist.argmin(axis=1)
        near = dist[np.arange(len(t)), j] <= a["belief_radius"] + slack
        return np.where(near, j, -1).astype(np.int32)

    def true_path_steps(self, slots: np.ndarray, horizon: float | None = None) -> np.ndarray:
        """For every believed body [B] matched to world slot ``slots`` (:meth:`believed_slots`), how many states
        after its step its slot's true path continues (0: matched to none): up to ``horizon`` s (the belief's
        last path time), the episode's end, the slot's deactivation or its respawn (:data:`RESPAWN_SPEED`)."""
        a = self.arrays
        if not self.has_beliefs:
            return np.zeros(0, np.int16)
        o, dt = a["belief_offsets"], float(self.meta["dt"])
        if len(slots) != o[-1]:
            raise InputError(f"slots: {len(slots)} for the recording's {int(o[-1])} believed bodies")
        n = int(round((horizon if horizon is not None else self.meta["belief_times"][-1]) / dt))
        t = np.repeat(np.arange(len(o) - 1), np.diff(o))
        j = np.maximum(slots, 0)
        u = np.minimum(t[:, None] + np.arange(n + 1), len(a["ego_pos"]) - 1)  # [B,n+1] states t .. t+n
        pos, on = a["intr_pos"][u, j[:, None]], a["active"][u, j[:, None]]
        jump = np.linalg.norm(np.diff(pos, axis=1), axis=-1) > RESPAWN_SPEED * dt
        ok = on[:, 1:] & on[:, :1] & ~jump & (t[:, None] + np.arange(1, n + 1) < len(a["ego_pos"]))
        steps = np.cumprod(ok, axis=1).sum(axis=1)
        return np.where(slots >= 0, steps, 0).astype(np.int16)

    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in self.arrays.values()))

    def save(self, path: str | os.PathLike) -> Path:
        """Write atomically (``.npz``, deflated, versioned and hashed)."""
        return save_arrays(path, KIND, VERSION, self.arrays, self.meta, compress=True)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Recording":
        """Read and verify a recording; anything else raises DataFormatError."""
        arrays, meta = load_arrays(path, KIND, READS)
        if "fallback" in arrays and "forced_nearest" not in arrays:  # a version-1 recording
            arrays["forced_nearest"] = arrays.pop("fallback")
        missing = sorted(set(COLUMNS) - set(arrays))
        if missing:
            raise DataFormatError(f"{path}: recording without the columns {', '.join(missing)}")
        check_beliefs(arrays, meta, path)
        return cls(arrays, meta)


def from_record(rec: EpisodeRecord, world: WorldConfig, meta: dict[str, Any] | None = None, scenes: Any = None,
                nominal: NominalConfig | None = None) -> Recording:
    """Build a recording from an episode run with ``keep_observations``, ``keep_traces`` and ``record``.

    Args:
        rec: the episode.
        world: its world settings (time step, radii, planes).
        meta: identity to keep (method, label, block, index, checkpoint ...).
        scenes: a :class:`era.retrieval.scenes.SceneStore` for the retrieved entries' stored scenes.
        nominal: the nominal-velocity settings (for controllers that report no decomposition).
    """
    if rec.world is None or len(rec.observations) != rec.steps or len(rec.traces) != rec.steps:
        raise InputError("record: run the episode with keep_observations, keep_traces and record on")
    T = rec.steps
    k = max((len(candidates(tr)) for tr in rec.traces), default=0)
    cols = trace_columns(rec.traces, T, k)
    goal_delta = rec.goal[None, :] - rec.positions[:-1]
    nom = np.array([tr["nominal"] if "nominal" in tr else [np.nan] * 3 for tr in rec.traces]).reshape(T, 3)
    res = np.array([tr["residual"] if "residual" in tr else [np.nan] * 3 for tr in rec.traces]).reshape(T, 3)
    own = ~np.isnan(nom).any(axis=1) & ~np.isnan(res).any(axis=1)
    if T:
        fallback_nominal = nominal_velocity(goal_delta, nominal or NominalConfig())
        nom = np.where(own[:, None], nom, fallback_nominal)
        res = np.where(own[:, None], res, rec.commands - nom)
    offsets, events = event_columns(rec.observations)
    arrays = {
        "ego_pos": f32(rec.positions), "ego_vel": f32(rec.velocities), "command": f32(rec.commands),
        "nominal": f32(nom), "residual": f32(res), "outcome": rec.outcome.astype(np.int8),
        "min_surface": f32(rec.min_surface), "decision_s": f32(rec.decision_s),
        "intr_pos": f32(rec.world["intr_pos"]), "intr_type": rec.world["intr_type"].astype(np.int8),
        "intr_radius": f32(rec.world["intr_radius"]), "active": rec.world["active"].astype(bool),
        "event_offsets": offsets, "events": events, **cols, **scene_columns(cols, scenes),
        **belief_columns(rec.traces),
    }
    info = {
        "method": None, "label": None, "block": None, "index": None, "checkpoint": None, **(meta or {}),
        "seed": int(rec.seed), "start": rec.start.tolist(), "goal": rec.goal.tolist(), "reached": bool(rec.reached),
        "steps": T, "dt": world.dt, "ego_radius": world.ego_radius, "warning_distance": world.warning_distance,
        "goal_radius": world.goal_radius, "ground": bool(world.ground), "ceiling": world.ceiling,
        "intruder_radius": list(world.intruder_radius),
        "residual": "controller" if (own.all() if T else True) else "command minus nominal where the controller reports none",
        "failsafe_flags": list(FAILSAFE_FLAGS), "era_version": __version__,
    }
    if "belief_offsets" in arrays:
        info.update(belief_times=path_times(), belief_models=list(MODELS))
    return Recording(arrays, info)


def scenes_of(controller: Controller) -> Any:
    """The scene store of the ERA checkpoint behind ``controller`` (unwrapping a Failsafe), or None."""
    seen = 0
    c: Any = controller
    while c is not None and seen < 8:
        ckpt = getattr(c, "checkpoint", None)
        if ckpt is not None and hasattr(ckpt, "bank"):
            return getattr(ckpt, "scenes", None)
        c = getattr(c, "controller", None)
        seen += 1
    return None


def record_episode(world: Any, controller: Controller, seed: int, meta: dict[str, Any] | None = None,
                   scenes: Any = None, **kwargs: Any) -> tuple[EpisodeRecord, Recording]:
    """Run one episode (``run_episode``'s arguments) keeping everything, and its recording.

    The controller decides through ``act_with_trace`` (the same commands as ``act``), so a
    recorded episode's decision times include building its trace.
    """
    rec = run_episode(world, controller, seed, keep_observations=True, keep_traces=True, record=True, **kwargs)
    return rec, from_record(rec, world.config, meta, scenes if scenes is not None else scenes_of(controller))


def recording_name(label: str, block: str, index: int) -> str:
    """A file name for one benchmark episode's recording: ``LABEL_BLOCK_INDEX.npz`` (safe characters)."""
    safe = lambda s: "".join(ch if ch.isalnum() or ch in "-." else "-" for ch in str(s))  # noqa: E731
    return f"{safe(label)}_{safe(block)}_{int(index):03d}.npz"


#: Every column a recording holds.
COLUMNS = (
    "ego_pos", "ego_vel", "command", "nominal", "residual", "outcome", "min_surface", "decision_s", "intr_pos",
    "intr_type", "intr_radius", "active", "event_offsets", "events", "retrieved", "forced_nearest", "coverage_fallback",
    "chosen_cluster",
    "latent_energy", "confidence", "failsafe", *(c for c, _, _ in CANDIDATE_COLUMNS.values()), "cand_action",
    "cand_scene", "scene_source", "scene_episode", "scene_step", "scene_found", "scene_offsets", "scene_events",
    "scene_context",
)


def describe_recordings(folder: str | os.PathLike) -> str:
    """One line on the recordings in ``folder``: how many, their steps and bytes per 1,000 steps."""
    files = sorted(Path(folder).glob("*.npz"))
    if not files:
        return f"no recording in {folder}"
    steps = sum(int(_header(f).get("meta", {}).get("steps") or 0) for f in files)
    size = sum(f.stat().st_size for f in files)
    per = size / max(steps, 1) * 1000
    return (f"recordings -> {folder}: {len(files)} episodes, {steps} steps, {size / 1e6:.1f} MB "
            f"({per / 1e6:.2f} MB per 1,000 steps); `era replay FILE... --out DIR` draws them. Their reaction "
            f"times include building each decision's trace")


def _header(path: Path) -> dict[str, Any]:
    """The header of an ERA .npz alone (no array read, no hash check: for summaries only)."""
    with np.load(path, allow_pickle=False) as z:
        return json.loads(z[HEADER].tobytes().decode())
