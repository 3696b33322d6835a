"""The failsafe's row checks: which environment rows of a batch are valid observations, judged
one by one with :func:`era.world.events.make_observation`'s own checks, so one bad row does not
ground the others, and how old each row's stamp is."""

from __future__ import annotations

from typing import Any

import numpy as np

from era.errors import InputError
from era.world.events import Observation, make_observation, validate

_FIELDS = ("events", "mask", "ego_velocity", "goal_delta")
_REASON_CHARS = 300


def reason(exc: BaseException) -> str:
    """One line for a trace: ERA's own errors as they are, anything else with its type."""
    try:
        text = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
    except Exception:  # an exception that cannot even print itself
        text = type(exc).__name__
    return text[:_REASON_CHARS]


def take_rows(obs: Observation, rows: np.ndarray) -> Observation:
    """Rows of an already validated observation (no second validation)."""
    return Observation(obs.events[rows], obs.mask[rows], obs.ego_velocity[rows], obs.goal_delta[rows])


def check_rows(obs: Any, batch_size: int) -> tuple[np.ndarray, list[str | None], Observation | None]:
    """Judge each environment row of ``obs`` with :func:`make_observation`'s own checks.

    Args:
        obs: anything; an :class:`Observation` of ``batch_size`` rows can pass.
        batch_size: the number of rows the caller expects.

    Returns:
        ``valid`` [B] bool, one reason per row (``None`` for a valid row) and the valid rows
        as one validated Observation (``None`` when no row is valid). Never raises.
    """
    B = batch_size
    try:
        whole = validate(obs)
        if whole.batch_size == B:
            return np.ones(B, dtype=bool), [None] * B, whole
        raise InputError(f"observation: a batch of {whole.batch_size}, expected {B} (the batch size of reset)")
    except Exception as exc:  # anything a caller hands us is judged, never raised
        reasons: list[str | None] = [reason(exc)] * B
    whole_reasons = list(reasons)
    valid = np.zeros(B, dtype=bool)
    try:  # split into rows only if every field is an array with B rows
        parts = [np.asarray(getattr(obs, f)) for f in _FIELDS]
        if any(p.ndim == 0 or p.shape[0] != B for p in parts):
            return valid, reasons, None
        for b in range(B):  # the failure path only: a clean batch passed validate above
            try:
                make_observation(*(p[b : b + 1] for p in parts))
            except Exception as exc:
                reasons[b] = reason(exc).replace("[env 0,", f"[env {b},")  # the row's index in the batch
            else:
                valid[b], reasons[b] = True, None
        if not valid.any():
            return valid, whole_reasons, None
        return valid, reasons, make_observation(*(p[valid] for p in parts))
    except Exception:  # rows that cannot be read are invalid, for the reason the batch failed
        return np.zeros(B, dtype=bool), whole_reasons, None


def stamp_ages(stamp: Any, now: float, batch_size: int) -> np.ndarray:
    """[B] seconds from each stamp to ``now`` (0 without a stamp, NaN if unreadable). Never raises."""
    if stamp is None:
        return np.zeros(batch_size)
    try:
        s = np.asarray(stamp, dtype=np.float64)
        if s.ndim > 1:
            raise InputError("stamp: expected a number or one per row")
        with np.errstate(all="ignore"):
            return now - np.broadcast_to(s, (batch_size,))
    except Exception:
        return np.full(batch_size, np.nan)
