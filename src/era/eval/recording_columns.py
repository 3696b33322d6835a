"""The columns of a flight recording (:mod:`era.eval.recording`), built from one episode's steps:
its event lists, its decision traces and the stored scenes of the entries it retrieved."""

from __future__ import annotations

from typing import Any

import numpy as np

from era.world.events import REL_POS, REL_VEL, TYPE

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
    fallback = np.zeros(T, bool)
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
        fallback[t] = bool(tr.get("fallback"))
        coverage[t] = tr.get("fallback_command") is not None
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
    out.update(retrieved=retrieved, fallback=fallback, coverage_fallback=coverage, chosen_cluster=chosen,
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
