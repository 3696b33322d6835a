"""A failsafe around any controller for flight loops: bad input gives a safe command, never an exception.

Everywhere else validation is strict (a malformed observation raises InputError), which is
right for data sets and training but, in flight, leaves a dead controller. :class:`Failsafe`
wraps a controller and judges every environment row of a batch on its own, so one bad row
does not ground the others. A row is, in this order of precedence:

* ``invalid``: its observation fails :func:`era.world.events.make_observation`'s checks (NaN/inf,
  ``|x| > MAX_MAGNITUDE``, masked rows with data, bad type codes, wrong shapes or dtypes).
  A batch that cannot be split into rows (``None``, a dict, a batch of another size than
  ``reset`` was given) is invalid in every row;
* ``stale``: valid, but its stamp is more than ``max_age_s`` away from the clock;
* ``error``: valid and fresh, but the wrapped controller raised;
* ``bad_command``: the wrapped controller's command for it is non-finite, faster than
  ``v_max``, or the command batch has the wrong shape.

The safe command of an ``invalid`` or ``stale`` row is the VPF teacher's command on the row's
last good (valid, fresh) observation if that is at most ``last_good_max_age_s`` old
(``vpf-last-good``), otherwise ``brake``: zero velocity, which the ego's velocity tracker
reaches decelerating at ``a_max``. An ``error`` or ``bad_command`` row has a valid observation,
so it gets the VPF command on it (``vpf``). Every output is finite, [B,3], norm ≤ ``v_max``.
"""

from __future__ import annotations

import time
from numbers import Integral
from typing import Any, Callable

import numpy as np

from era.codes import EVENT_DIM
from era.controllers.base import Controller
from era.controllers.config import FailsafeConfig
from era.controllers.vpf import VPFController
from era.errors import InputError
from era.world.actions import speed_clip
from era.world.events import Observation, make_observation, validate

#: Why the failsafe acted on a row (``None`` in a trace: it did not).
FLAGS = ("invalid", "stale", "error", "bad_command")
#: The safe commands it can give.
SAFE_ACTIONS = ("vpf-last-good", "vpf", "brake")

class Failsafe(Controller):
    """A controller that never raises in ``act``: bad rows are flagged, counted and given a safe command.

    Args:
        controller: the controller to protect (any :class:`Controller`).
        config: ages, the speed tolerance and the VPF teacher of the safe commands.
        clock: seconds, the clock ``stamp`` is read on (default :func:`time.monotonic`); a
            constructor argument rather than a config field so configs stay plain data.

    ``name``, ``v_max``, :meth:`row_fields` and ``privileged`` (with ``see``) are the wrapped
    controller's, so result rows keep the method's name; a trace's
    ``failsafe`` key and the ``failsafe_*`` counters of :meth:`stats` say what the failsafe did.
    The wrapped controller is asked about the valid, fresh rows only, as one sub-batch in order
    (a controller with per-row state, a world model's tracks or MPPI's warm start, starts afresh on a
    sub-batch of another size: its memory of the rows is lost then, never mixed up; the oracle's
    truth snapshot covers the whole batch, so on a partial batch it raises and the teacher
    steps in); a clean batch is passed through unchanged, and so is its command, bit for bit.
    Only ``Exception`` is caught: KeyboardInterrupt and SystemExit still stop the loop.
    """

    def __init__(self, controller: Controller, config: FailsafeConfig | None = None,
                 clock: Callable[[], float] | None = None):
        if not callable(getattr(controller, "act", None)):
            raise InputError(f"controller: expected a Controller, got {type(controller).__name__}")
        v_max = getattr(controller, "v_max", None)
        if not (isinstance(v_max, (int, float)) and np.isfinite(v_max) and v_max > 0):
            raise InputError(f"controller.v_max: expected a finite speed > 0, got {v_max!r}")
        self.controller = controller
        # the rows it asks about are validated already: a Controller's own check is not run again
        ours = isinstance(controller, Controller)
        self._inner_act = controller._act if ours else controller.act
        self._inner_trace = controller._act_with_trace if ours else controller.act_with_trace
        self.config = config or FailsafeConfig()
        self.clock = clock or time.monotonic
        self.teacher = VPFController(self.config.teacher)
        self.batch_size: int | None = None  # known at reset, or from the first observation
        self._counts = self._zero_counts()

    # -- the contract, delegated ---------------------------------------------------------

    @property
    def name(self) -> str:  # type: ignore[override]
        return self.controller.name

    @property
    def v_max(self) -> float:  # type: ignore[override]
        return float(self.controller.v_max)

    def row_fields(self) -> dict[str, Any]:
        return self.controller.row_fields()

    @property
    def privileged(self) -> bool:  # type: ignore[override]
        return bool(getattr(self.controller, "privileged", False))

    def see(self, truth: Any) -> None:
        """Hand the true state on to a privileged wrapped controller (the oracle)."""
        self.controller.see(truth)

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        """Reset the wrapped controller, forget every last good observation, zero the counters."""
        if not (isinstance(batch_size, Integral) and not isinstance(batch_size, bool) and batch_size >= 1):
            raise InputError(f"batch_size: expected an integer >= 1, got {batch_size!r}")
        super().reset(seed, int(batch_size))
        self.controller.reset(seed=seed, batch_size=int(batch_size))
        self._forget(int(batch_size))
        self._counts = self._zero_counts()

    def stats(self) -> dict[str, int]:
        """The wrapped controller's counters plus the failsafe's (rows, not calls):
        ``failsafe_decisions`` (rows decided), ``failsafe_steps`` (rows the failsafe acted on),
        one counter per flag (``failsafe_invalid`` ...) and per safe action (``failsafe_brake`` ...)."""
        try:
            inner = dict(self.controller.stats())
        except Exception:  # counters are a report, not a reason to fail
            inner = {}
        return {**inner, **self._counts}

    def act(self, obs: Any, stamp: Any = None) -> np.ndarray:
        """Velocity commands [B,3] (m/s) for whatever ``obs`` is; never raises.

        Args:
            obs: an :class:`Observation` of the batch size given to :meth:`reset` (anything else
                is invalid in every row).
            stamp: when ``obs`` was taken, on the failsafe's clock (s): a number or one per row
                [B]; ``None`` means now. Unreadable stamps make every valid row stale.
        """
        return self._step(obs, stamp, trace=False)[0]

    def act_with_trace(self, obs: Any, stamp: Any = None) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """Commands plus one trace per row: the wrapped controller's, or the failsafe's own, each
        with ``failsafe`` (``None`` or a flag of :data:`FLAGS`) and ``safe_action`` (``None`` or
        one of :data:`SAFE_ACTIONS`)."""
        return self._step(obs, stamp, trace=True)

    def _act(self, obs: Observation) -> np.ndarray:
        return self._step(obs, None, trace=False)[0]

    # -- the step ------------------------------------------------------------------------

    def _step(self, obs: Any, stamp: Any, trace: bool) -> tuple[np.ndarray, list[dict[str, Any]]]:
        cfg = self.config
        if self.batch_size is None:
            self._forget(self._batch_of(obs))
        B = self.batch_size
        now = self._now()
        valid, reasons, good = check_rows(obs, B)
        age = stamp_ages(stamp, now, B)
        with np.errstate(invalid="ignore"):
            fresh = valid & (np.abs(age) <= cfg.max_age_s)
        flags: list[str | None] = [None] * B
        for b in np.flatnonzero(~valid):
            flags[b] = "invalid"
        for b in np.flatnonzero(valid & ~fresh):
            flags[b] = "stale"
            reasons[b] = f"stamp: {age[b]:.3g} s from the clock, more than max_age_s = {cfg.max_age_s:g}"
        out = np.zeros((B, 3))
        actions: list[str | None] = [None] * B
        inner: list[dict[str, Any] | None] = [None] * B
        rows = np.flatnonzero(fresh)
        if rows.size:
            cur = good if fresh[valid].all() else take_rows(good, fresh[valid])
            self._memory.remember(rows, cur, now - age[rows])  # when each was taken (fresh: a finite age)
            ok, cmd, why, traces = self._ask(cur, trace)
            if ok.any():
                out[rows[ok]] = cmd[ok]
            if trace:
                for j, b in enumerate(rows):
                    inner[b] = traces[j]
            failed = ~ok
            if failed.any():
                for j in np.flatnonzero(failed):
                    flags[rows[j]], reasons[rows[j]] = why[j]
                cmd_safe, taken = self._teacher(take_rows(cur, failed), "vpf")
                out[rows[failed]] = cmd_safe
                for b, a in zip(rows[failed], taken):
                    actions[b] = a
        held = np.flatnonzero(~fresh)
        if held.size:
            with np.errstate(invalid="ignore"):
                young = (now - self._memory.time[held]) <= cfg.last_good_max_age_s
            if young.any():
                cmd_safe, taken = self._teacher(self._memory.observation(held[young]), "vpf-last-good")
                out[held[young]] = cmd_safe
                for b, a in zip(held[young], taken):
                    actions[b] = a
            for b in held[~young]:
                actions[b] = "brake"  # out is already zero
        self._count(flags, actions)
        if not trace:
            return out, []
        return out, self._traces(out, flags, actions, reasons, inner, age, now)

    def _ask(self, obs: Observation, trace: bool) -> tuple[np.ndarray, np.ndarray | None, list, list | None]:
        """The wrapped controller's commands on clean rows: which rows are fine, the commands,
        and for each failed row its flag and reason."""
        n = obs.batch_size
        try:
            if trace:
                cmd, traces = self._inner_trace(obs)
            else:
                cmd, traces = self._inner_act(obs), None
        except Exception as exc:  # a controller that raises is grounded, not the vehicle
            return np.zeros(n, dtype=bool), None, [("error", reason(exc))] * n, [None] * n
        try:
            c = np.asarray(cmd, dtype=np.float64)
            if c.shape != (n, 3):
                raise InputError(f"command: expected shape {[n, 3]}, got {list(c.shape)}")
        except Exception as exc:
            return np.zeros(n, dtype=bool), None, [("bad_command", reason(exc))] * n, [None] * n
        with np.errstate(all="ignore"):
            speed = np.sqrt(np.einsum("bk,bk->b", c, c))
            ok = np.isfinite(c).all(axis=1) & (speed <= self.v_max * (1.0 + self.config.speed_tolerance))
        why = [None] * n if ok.all() else [
            None if k else ("bad_command", f"command: {c[j].tolist()} is non-finite or faster than v_max = {self.v_max:g}")
            for j, k in enumerate(ok)]
        return ok, c, why, self._clean_traces(traces, n) if trace else None

    def _teacher(self, obs: Observation, action: str) -> tuple[np.ndarray, list[str]]:
        """The VPF command on validated rows, clipped to ``v_max``; rows it cannot serve brake."""
        n = obs.batch_size
        try:
            with np.errstate(all="ignore"):
                cmd = speed_clip(np.asarray(self.teacher.act(obs), dtype=np.float64).reshape(n, 3), self.v_max)
                ok = np.isfinite(cmd).all(axis=1)
        except Exception:  # the teacher acts on clean rows; braking is the last resort
            cmd, ok = np.zeros((n, 3)), np.zeros(n, dtype=bool)
        cmd[~ok] = 0.0
        return cmd, [action if k else "brake" for k in ok]

    def _forget(self, batch_size: int) -> None:
        """Empty last-good memory for ``batch_size`` rows (no row has a good observation yet)."""
        self.batch_size = batch_size
        self._memory = LastGood(batch_size)

    # -- small helpers -------------------------------------------------------------------

    @staticmethod
    def _batch_of(obs: Any) -> int:
        """The batch size of a first observation seen before any reset (1 if unreadable)."""
        try:
            b = int(np.shape(obs.events)[0])
            return b if b >= 1 else 1
        except Exception:
            return 1

    def _now(self) -> float:
        try:
            return float(self.clock())
        except Exception:  # no clock: every stamp is stale, every memory too old
            return float("nan")

    def _clean_traces(self, traces: Any, n: int) -> list[dict[str, Any]]:
        try:
            out = [dict(t) for t in traces]
            if len(out) == n:
                return out
        except Exception:  # a controller without traces still gets one per row
            pass
        return [{"controller": self.name} for _ in range(n)]

    @staticmethod
    def _zero_counts() -> dict[str, int]:
        return {"failsafe_decisions": 0, "failsafe_steps": 0,
                **{f"failsafe_{f}": 0 for f in FLAGS},
                **{f"failsafe_{a.replace('-', '_')}": 0 for a in SAFE_ACTIONS}}

    def _count(self, flags: list[str | None], actions: list[str | None]) -> None:
        c = self._counts
        c["failsafe_decisions"] += len(flags)
        if not any(flags):
            return
        for f, a in zip(flags, actions):
            if f is not None:
                c["failsafe_steps"] += 1
                c[f"failsafe_{f}"] += 1
                c[f"failsafe_{a.replace('-', '_')}"] += 1

    def _traces(self, out, flags, actions, reasons, inner, age, now) -> list[dict[str, Any]]:
        traces = []
        for b, (f, a) in enumerate(zip(flags, actions)):
            if f is None:
                traces.append({**inner[b], "failsafe": None, "safe_action": None})
                continue
            t: dict[str, Any] = {"controller": self.name, "failsafe": f, "safe_action": a, "reason": reasons[b],
                                 "command": out[b].tolist()}
            if f == "stale":
                t["age_s"] = float(age[b]) if np.isfinite(age[b]) else None
            if a == "vpf-last-good":
                t["last_good_age_s"] = float(now - self._memory.time[b])
            traces.append(t)
        return traces


# -- the row checks: which rows of a batch are valid observations (one bad row grounds no other), and stamps' ages --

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


# -- the per-row memory: each row's last good (valid, fresh) observation and when it was taken ---------------

class LastGood:
    """Last good observations of ``batch_size`` rows, events packed to the front so the memory is
    only as wide as the longest list; ``time`` [B] is when each was taken (``-inf``: none yet)."""

    def __init__(self, batch_size: int):
        self.batch_size = batch_size
        self.events = np.zeros((batch_size, 0, EVENT_DIM))
        self.mask = np.zeros((batch_size, 0), dtype=bool)
        self.ego = np.zeros((batch_size, 3))
        self.goal = np.zeros((batch_size, 3))
        self.time = np.full(batch_size, -np.inf)

    def remember(self, rows: np.ndarray, obs: Observation, taken: np.ndarray) -> None:
        """Keep ``obs`` (validated, one row per entry of ``rows``) as those rows' last good observation."""
        if rows.size == self.batch_size:  # every row good (the usual step): a copy of the batch
            self.events, self.mask = obs.events.copy(), obs.mask.copy()
            self.ego, self.goal = obs.ego_velocity.copy(), obs.goal_delta.copy()
            self.time = np.array(taken, dtype=np.float64)
            return
        order = np.argsort(~obs.mask, axis=1, kind="stable")
        ev = np.take_along_axis(obs.events, order[..., None], axis=1)
        mk = np.take_along_axis(obs.mask, order, axis=1)
        K, W = mk.shape[1], self.mask.shape[1]
        if K > W:
            self.events = np.pad(self.events, ((0, 0), (0, K - W), (0, 0)))
            self.mask = np.pad(self.mask, ((0, 0), (0, K - W)))
        self.events[rows] = 0.0
        self.mask[rows] = False
        self.events[rows, :K] = ev
        self.mask[rows, :K] = mk
        width = int(self.mask.sum(axis=1).max(initial=0))
        self.events, self.mask = self.events[:, :width], self.mask[:, :width]
        self.ego[rows] = obs.ego_velocity
        self.goal[rows] = obs.goal_delta
        self.time[rows] = taken

    def observation(self, rows: np.ndarray) -> Observation:
        """The remembered observation of ``rows``."""
        return Observation(self.events[rows], self.mask[rows], self.ego[rows], self.goal[rows])
