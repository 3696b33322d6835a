"""Motion models of each track, estimated from its own history: how a tracked body will move next.

Every detected step, a track's filtered absolute velocity joins its history (the last
``MotionConfig.history`` detections, stamped with their step). Each model is fitted on the history
but its last ``holdout`` samples, and scored by how well it predicts those held-out velocities:

- ``cv``: the velocity held (today's forecast);
- ``sway``: a base velocity plus a sinusoid, ``v(t) = c + a·sin ωt + b·cos ωt`` (a bird's lateral
  oscillation), least squares for each ω on a grid, the best ω kept;
- ``pursuit``: a turn whose rate follows the bearing: each step the velocity turns toward the ego
  (the line of sight the track's history keeps beside its velocity) by at most a fitted largest
  rate, at constant speed, as a pure pursuer with a turn-rate limit flies; the forecast chases the
  ego along its current velocity. A drone's model only: birds sway, they do not chase;
- ``turn``: a coordinated turn, the horizontal heading and the speed each linear in time over the
  last ``turn_window`` samples (a manoeuvring intruder).

The models are tried in turn (``cv``, ``turn``, ``pursuit``, ``sway``): each replaces the one chosen
before only where its held-out error is below ``improvement`` times that one's (and above the noise
floor): predictive validation, so that every model is judged by the one thing the forecast needs. A
pursuer still turning at its largest rate flies a constant turn, which the turn model fits as well;
once the bearing no longer asks for the largest rate, only the pursuit predicts it. The chosen model
is refitted on the whole history and its held-out error sets the track's uncertainty growth (m/s):
what its forecast subtracts from the clearance, per second ahead. A track too young to fit flies
``cv`` and grows by ``young_growth``. Nothing here reads the world's truth: only the tracker's state, step by step.

Each row's parameters, ``[B,T,PARAMS]`` per track slot (:data:`PARAM_NAMES`), are what the
forecast's kernel reads; positions over the horizon follow :func:`body_positions`, the definition.
"""

from __future__ import annotations

import numba
import numpy as np

from era.codes import BIRD, STATIC
from era.forecast.config import MODELS, MotionConfig

CV, SWAY, TURN, PURSUIT = (MODELS.index(name) for name in ("cv", "sway", "turn", "pursuit"))

#: The parameter vector of one track (``MotionModels.params[b, t]``): the model's code, its velocity terms
#: (``c``: the velocity, or the sway's base; ``a``, ``b``: the sway's sine and cosine terms), ``omega``
#: (rad/s), ``turn_rate`` (rad/s; a pursuit's largest), ``accel`` (m/s²), ``since`` (s since the last sample), ``growth`` (the
#: uncertainty radius's, m/s) and ``radius`` (its value now, m: set per listed row, a coasting track's).
PARAM_NAMES = ("model", "cx", "cy", "cz", "ax", "ay", "az", "bx", "by", "bz", "omega", "turn_rate", "accel",
               "since", "growth", "radius")
MODEL, C0, A0, B0, OMEGA, TURN_RATE, ACCEL, SINCE, GROWTH, RADIUS = 0, 1, 4, 7, 10, 11, 12, 13, 14, 15
PARAMS = len(PARAM_NAMES)

#: The sway fit's sines and cosines are tabled for sample lags up to this many steps (longer: computed).
TRIG_LAGS = 128


class MotionModels:
    """Each track slot's history and fitted model, for a batch of environments (reset per episode).

    ``observe(tracker)`` after every :meth:`era.forecast.tracker.Tracker.step`; ``params`` then holds
    every slot's model (``PARAM_NAMES``), ``rows(slot)`` the parameters of a tracked list's rows.
    """

    def __init__(self, config: MotionConfig | None = None, dt: float = 0.05):
        self.config = config or MotionConfig()
        self.dt = float(dt)
        cfg = self.config
        self._omegas = 2.0 * np.pi * np.linspace(cfg.sway_hz[0], cfg.sway_hz[1], cfg.sway_grid)
        lags = np.arange(-TRIG_LAGS, TRIG_LAGS + 1) * self.dt  # sin and cos of ω·lag·dt, made once
        self._trig = np.stack([np.sin(self._omegas[:, None] * lags), np.cos(self._omegas[:, None] * lags)], axis=1)
        self._allowed = np.array([name in cfg.models for name in MODELS])
        self._terms = np.array([cfg.holdout, cfg.min_samples, cfg.turn_window, cfg.improvement, cfg.noise_floor,
                                cfg.uncertainty_sigmas, cfg.young_growth, self.dt, cfg.min_turn_speed, cfg.refit_every],
                               np.float64)
        self.reset(1, 1)

    def reset(self, batch_size: int = 1, slots: int = 1) -> None:
        """Forget every history: a new episode in each of ``batch_size`` environments of ``slots`` tracks."""
        B, T, H = int(batch_size), int(slots), self.config.history
        self.velocity = np.zeros((B, T, H, 3))
        self.sight = np.zeros((B, T, H, 3))  # the line of sight to the ego at each sample (ego − track)
        self.stamp = np.zeros((B, T, H), np.int64)
        self.count = np.zeros((B, T), np.int64)
        self.pending = np.zeros((B, T), np.int64)  # detections since the slot's model was last fitted
        self.params = np.zeros((B, T, PARAMS))
        self.clock = 0

    def observe(self, tracker) -> None:
        """Take the tracker's state after its step: a detected track's velocity (and its line of sight to the
        ego) joins its history and its model is refitted; a coasting one keeps its model, one step older; a
        dead or new one starts over."""
        if tracker.alive.shape != self.count.shape:
            self.reset(*tracker.alive.shape)
        observe_tracks(tracker.alive, tracker.kind, tracker.velocity, tracker.ego, tracker.position, tracker.misses,
                       tracker.age, self.velocity, self.sight, self.stamp, self.count, self.pending, self.params,
                       self.clock, self._omegas, self._trig, self._allowed, self._terms)
        self.clock += 1

    def rows(self, slot: np.ndarray, radius: np.ndarray | None = None) -> np.ndarray:
        """[B,K,PARAMS] the models of a tracked list's rows (``TrackedList.track``; -1: a plane or an
        untracked detection, which flies ``cv`` with no growth), with ``radius`` [B,K] as each row's
        uncertainty radius now (None: 0)."""
        return row_params(self.params, np.ascontiguousarray(slot, dtype=np.int64),
                          _NO_RADIUS if radius is None else np.ascontiguousarray(radius, dtype=np.float64),
                          radius is not None)


_NO_RADIUS = np.zeros((1, 1))


@numba.njit(cache=True, nogil=True)
def turned_velocity(p):  # pragma: no cover - compiled
    """A turn's velocity [3] now: its fitted one (at its last sample) turned by ``turn_rate·since`` and its
    speed moved by ``accel·since`` (never below 0)."""
    yaw = p[11] * p[13]
    c, s = np.cos(yaw), np.sin(yaw)
    vx, vy = c * p[1] - s * p[2], s * p[1] + c * p[2]
    sp = np.hypot(p[1], p[2])
    scale = max(sp + p[12] * p[13], 0.0) / max(sp, 1e-12)
    return np.array([vx * scale, vy * scale, p[3]])


@numba.njit(cache=True, nogil=True)
def row_params(params, slot, radius, has_radius):  # pragma: no cover - compiled
    """:meth:`MotionModels.rows`: each row's slot parameters (zeros for -1), its radius set."""
    B, K = slot.shape
    out = np.zeros((B, K, params.shape[2]))
    for b in range(B):
        for j in range(K):
            t = slot[b, j]
            if t >= 0:
                out[b, j, :] = params[b, t, :]
            if has_radius:
                out[b, j, 15] = radius[b, j]
    return out


@numba.njit(cache=True, nogil=True)
def pursued(vx, vy, vz, lx, ly, lz, step, speed):  # pragma: no cover - compiled
    """A velocity turned toward the line of sight ``l`` by at most ``step`` rad in the plane they span, at
    ``speed`` (head-on: to its left): :func:`era.world.state.pursue`, the world's pursuer, one body."""
    ln = max(np.sqrt(lx * lx + ly * ly + lz * lz), 1e-12)
    ux, uy, uz = lx / ln, ly / ln, lz / ln
    vn = max(np.sqrt(vx * vx + vy * vy + vz * vz), 1e-12)
    ax, ay, az = vx / vn, vy / vn, vz / vn
    cos = min(max(ax * ux + ay * uy + az * uz, -1.0), 1.0)
    angle = np.arccos(cos)
    if angle <= step:
        return ux * speed, uy * speed, uz * speed
    px, py, pz = ux - cos * ax, uy - cos * ay, uz - cos * az
    pn = np.sqrt(px * px + py * py + pz * pz)
    if pn > 1e-9:
        px, py, pz = px / pn, py / pn, pz / pn
    else:
        px, py, pz = -ay, ax, 0.0
    c, s = np.cos(step), np.sin(step)
    return (c * ax + s * px) * speed, (c * ay + s * py) * speed, (c * az + s * pz) * speed


@numba.njit(cache=True, nogil=True)
def turn_path(px, py, pz, p, dt, out):  # pragma: no cover - compiled
    """A turning body's positions ``out`` [N+1,3] now and after each of the next N physics steps, from
    ``(px, py, pz)`` and its model ``p`` [PARAMS]: its velocity now (:func:`turned_velocity`) moves it,
    then turns by ``turn_rate·dt`` about the vertical, its horizontal speed moved by ``accel·dt`` (never
    below 0)."""
    yaw = p[11] * dt
    c, s = np.cos(yaw), np.sin(yaw)
    w = turned_velocity(p)
    wx, wy, wz = w[0], w[1], w[2]
    out[0, 0], out[0, 1], out[0, 2] = px, py, pz
    for j in range(1, out.shape[0]):
        out[j, 0] = out[j - 1, 0] + wx * dt
        out[j, 1] = out[j - 1, 1] + wy * dt
        out[j, 2] = out[j - 1, 2] + wz * dt
        sp = np.hypot(wx, wy)
        wx, wy = c * wx - s * wy, s * wx + c * wy
        scale = max(sp + p[12] * dt, 0.0) / max(sp, 1e-12)
        wx, wy = wx * scale, wy * scale


@numba.njit(cache=True, nogil=True)
def pursuit_path(px, py, pz, vx, vy, vz, ex, ey, ez, step, dt, out):  # pragma: no cover - compiled
    """A pursuer's positions ``out`` [N+1,3] now and after each of the next N physics steps, relative to the
    ego's position now, stepped as the world steps one: move, then turn toward the ego (flying on at
    ``e``) by at most ``step`` rad (:func:`pursued`), at its speed now."""
    speed = np.sqrt(vx * vx + vy * vy + vz * vz)
    out[0, 0], out[0, 1], out[0, 2] = px, py, pz
    for j in range(1, out.shape[0]):
        px, py, pz = px + vx * dt, py + vy * dt, pz + vz * dt
        out[j, 0], out[j, 1], out[j, 2] = px, py, pz
        tj = j * dt
        vx, vy, vz = pursued(vx, vy, vz, ex * tj - px, ey * tj - py, ez * tj - pz, step, speed)


def body_positions(rel_pos: np.ndarray, vel: np.ndarray, params: np.ndarray, t: np.ndarray, dt: float,
                   ego_vel: np.ndarray | None = None) -> np.ndarray:
    """[n,K,3] where bodies at ``rel_pos`` [n,3] with velocity ``vel`` [n,3] and models ``params`` [n,PARAMS]
    are ``t`` [K] seconds ahead (the altitude bands aside). ``cv``: ``p + v·t``; ``sway``:
    ``p + c·t + (a/ω)(cos ωδ − cos ω(δ+t)) + (b/ω)(sin ω(δ+t) − sin ωδ)``, δ the time since the last
    sample; ``turn``: the velocity stepped every ``dt``, turned by ``turn_rate·dt`` about the vertical,
    its speed moved by ``accel·dt`` (never below 0), the position advanced by it before each turn, from
    the velocity its fit gives now (:func:`turned_velocity`); ``pursuit``: :func:`pursuit_path`, chasing
    an ego flying on at ``ego_vel`` [n,3] (None: hovering)."""
    out = np.empty((len(rel_pos), len(t), 3))
    for i in range(len(rel_pos)):
        model = int(params[i, MODEL])
        if model == PURSUIT:
            n = int(round(t[-1] / dt))
            path = np.empty((n + 1, 3))
            e = np.zeros(3) if ego_vel is None else ego_vel[i]
            pursuit_path(rel_pos[i, 0], rel_pos[i, 1], rel_pos[i, 2], vel[i, 0], vel[i, 1], vel[i, 2],
                         e[0], e[1], e[2], params[i, TURN_RATE] * dt, dt, path)
            out[i] = path[np.rint(t / dt).astype(int)]
            continue
        if model == SWAY:
            w, d = params[i, OMEGA], params[i, SINCE]
            c, a, b = params[i, C0:C0 + 3], params[i, A0:A0 + 3] / w, params[i, B0:B0 + 3] / w
            out[i] = (rel_pos[i] + t[:, None] * c + (np.cos(w * d) - np.cos(w * (d + t)))[:, None] * a
                      + (np.sin(w * (d + t)) - np.sin(w * d))[:, None] * b)
        elif model == TURN:
            path = np.empty((int(round(t[-1] / dt)) + 1, 3))
            turn_path(rel_pos[i, 0], rel_pos[i, 1], rel_pos[i, 2], np.ascontiguousarray(params[i], np.float64), dt,
                      path)
            out[i] = path[np.rint(t / dt).astype(int)]
        else:
            out[i] = rel_pos[i] + t[:, None] * vel[i]
    return out


@numba.njit(cache=True, nogil=True)
def _sway_fit(vel, stamp, lo, hi, last, omegas, trig, dt, out):  # pragma: no cover - compiled
    """Least squares of ``c + a·sin ωt + b·cos ωt`` on samples ``[lo, hi)`` (t relative to sample ``last``),
    the best ω of the grid: writes ``(c, a, b)`` into ``out[0:9]``, ``ω`` into ``out[9]``; returns the
    residual sum of squares (inf: no ω well posed)."""
    best = np.inf
    yy = 0.0
    for h in range(lo, hi):
        yy += vel[h, 0] * vel[h, 0] + vel[h, 1] * vel[h, 1] + vel[h, 2] * vel[h, 2]
    span = (stamp[hi - 1] - stamp[lo]) * dt
    A = np.empty((3, 3))
    R = np.empty((3, 3))
    X = np.empty((3, 3))
    lags = (trig.shape[2] - 1) // 2
    for f in range(omegas.shape[0]):
        w = omegas[f]
        if w * span < 0.5 * np.pi:  # less than a quarter period seen: a sinusoid and a trend look alike
            continue
        A[:] = 0.0
        R[:] = 0.0
        for h in range(lo, hi):
            lag = stamp[h] - stamp[last]
            if -lags <= lag <= lags:
                f0, f1, f2 = 1.0, trig[f, 0, lag + lags], trig[f, 1, lag + lags]
            else:
                f0, f1, f2 = 1.0, np.sin(w * lag * dt), np.cos(w * lag * dt)
            A[0, 0] += f0 * f0
            A[0, 1] += f0 * f1
            A[0, 2] += f0 * f2
            A[1, 1] += f1 * f1
            A[1, 2] += f1 * f2
            A[2, 2] += f2 * f2
            for j in range(3):
                R[0, j] += f0 * vel[h, j]
                R[1, j] += f1 * vel[h, j]
                R[2, j] += f2 * vel[h, j]
        A[1, 0], A[2, 0], A[2, 1] = A[0, 1], A[0, 2], A[1, 2]
        det = (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]) - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
               + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))
        if not det > 1e-9 * A[0, 0] ** 3:
            continue
        inv = np.empty((3, 3))
        inv[0, 0] = (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]) / det
        inv[0, 1] = (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) / det
        inv[0, 2] = (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) / det
        inv[1, 1] = (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) / det
        inv[1, 2] = (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) / det
        inv[2, 2] = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) / det
        inv[1, 0], inv[2, 0], inv[2, 1] = inv[0, 1], inv[0, 2], inv[1, 2]
        rss = yy
        for i in range(3):
            for j in range(3):
                X[i, j] = inv[i, 0] * R[0, j] + inv[i, 1] * R[1, j] + inv[i, 2] * R[2, j]
                rss -= X[i, j] * R[i, j]
        if rss < best:
            best = rss
            for i in range(3):
                for j in range(3):
                    out[3 * i + j] = X[i, j]
            out[9] = w
            out[10] = f
    return max(best, 0.0)


@numba.njit(cache=True, nogil=True)
def _turn_fit(vel, stamp, lo, hi, last, dt, min_speed, out):  # pragma: no cover - compiled
    """Heading and speed each linear in time on samples ``[lo, hi)`` (t relative to sample ``last``), the
    vertical velocity their mean: writes ``(heading, rate, speed, accel, vz)`` into ``out[0:5]``; returns
    False where the body is too slow for a heading or fewer than 3 samples are given."""
    n = hi - lo
    if n < 3:
        return False
    prev = 0.0
    st = 0.0
    stt = 0.0
    sh = 0.0
    sth = 0.0
    ss = 0.0
    sts = 0.0
    sz = 0.0
    for h in range(lo, hi):
        s = np.hypot(vel[h, 0], vel[h, 1])
        if s < min_speed:
            return False
        psi = np.arctan2(vel[h, 1], vel[h, 0])
        if h > lo:  # unwrap
            while psi - prev > np.pi:
                psi -= 2.0 * np.pi
            while psi - prev < -np.pi:
                psi += 2.0 * np.pi
        prev = psi
        th = (stamp[h] - stamp[last]) * dt
        st += th
        stt += th * th
        sh += psi
        sth += th * psi
        ss += s
        sts += th * s
        sz += vel[h, 2]
    den = n * stt - st * st
    if not den > 1e-12:
        return False
    rate = (n * sth - st * sh) / den
    acc = (n * sts - st * ss) / den
    out[0] = (sh - rate * st) / n
    out[1] = rate
    out[2] = (ss - acc * st) / n
    out[3] = acc
    out[4] = sz / n
    return True


@numba.njit(cache=True, nogil=True)
def _pursuit_fit(vel, sight, stamp, lo, hi, dt, min_speed):  # pragma: no cover - compiled
    """The largest turn rate (rad/s) of a pursuer seen on samples ``[lo, hi)``: each step's turn of the
    velocity, toward the line of sight it then had; the mean over the steps that turned less than the
    bearing asked (saturated), or the largest turn where none did. Returns -1 where the body is too slow
    for a heading, or turned away from the ego more than toward it."""
    toward = 0.0
    away = 0.0
    sat_sum = 0.0
    sat_n = 0
    largest = 0.0
    for h in range(lo + 1, hi):
        lag = stamp[h] - stamp[h - 1]
        v1, v2, los = vel[h - 1], vel[h], sight[h]
        s1 = np.sqrt(v1[0] * v1[0] + v1[1] * v1[1] + v1[2] * v1[2])
        s2 = np.sqrt(v2[0] * v2[0] + v2[1] * v2[1] + v2[2] * v2[2])
        ln = np.sqrt(los[0] * los[0] + los[1] * los[1] + los[2] * los[2])
        if s1 < min_speed or s2 < min_speed:
            return -1.0
        if lag <= 0 or ln < 1e-9:
            continue
        turn = np.arccos(min(max((v1[0] * v2[0] + v1[1] * v2[1] + v1[2] * v2[2]) / (s1 * s2), -1.0), 1.0))
        cos_b = min(max((v1[0] * los[0] + v1[1] * los[1] + v1[2] * los[2]) / (s1 * ln), -1.0), 1.0)
        bearing = np.arccos(cos_b)
        # the side the bearing asks for: the line of sight less its part along the velocity
        side = 0.0
        for j in range(3):
            side += (los[j] / ln - cos_b * v1[j] / s1) * v2[j]
        if side >= 0.0:
            toward += turn
        else:
            away += turn
        rate = turn / (lag * dt)
        largest = max(largest, rate)
        if bearing > 2.0 * turn:
            sat_sum += rate
            sat_n += 1
    if not toward > away:
        return -1.0
    return sat_sum / sat_n if sat_n else largest


@numba.njit(cache=True, nogil=True)
def _pursuit_error(vel, sight, stamp, lo, hi, last, rate, dt):  # pragma: no cover - compiled
    """Mean squared velocity error, per axis, of a pursuer turning at most ``rate`` toward its recorded
    lines of sight, flown from sample ``last`` at its speed then, on samples ``[lo, hi)``."""
    vx, vy, vz = vel[last, 0], vel[last, 1], vel[last, 2]
    speed = np.sqrt(vx * vx + vy * vy + vz * vz)
    at, err = stamp[last], 0.0
    for h in range(lo, hi):
        while at < stamp[h]:  # a missed detection's steps turn toward the sight of the sample ending them
            vx, vy, vz = pursued(vx, vy, vz, sight[h, 0], sight[h, 1], sight[h, 2], rate * dt, speed)
            at += 1
        ex, ey, ez = vel[h, 0] - vx, vel[h, 1] - vy, vel[h, 2] - vz
        err += ex * ex + ey * ey + ez * ez
    return err / (3.0 * max(hi - lo, 1))


@numba.njit(cache=True, nogil=True)
def _predicted_error(vel, stamp, lo, hi, last, model, coef, trig):  # pragma: no cover - compiled
    """Mean squared velocity error of a fitted model (``coef``: :func:`_sway_fit`'s or :func:`_turn_fit`'s,
    relative to sample ``last``; cv: the velocity at ``last`` held) on samples ``[lo, hi)``, per axis."""
    err = 0.0
    for h in range(lo, hi):
        lag = stamp[h] - stamp[last]
        th = lag * coef[15]
        if model == 1:
            lags, f = (trig.shape[2] - 1) // 2, int(coef[16])
            if -lags <= lag <= lags:
                sn, cs = trig[f, 0, lag + lags], trig[f, 1, lag + lags]
            else:
                sn, cs = np.sin(coef[9] * th), np.cos(coef[9] * th)
            px = coef[0] + coef[3] * sn + coef[6] * cs
            py = coef[1] + coef[4] * sn + coef[7] * cs
            pz = coef[2] + coef[5] * sn + coef[8] * cs
        elif model == 2:
            psi = coef[10] + coef[11] * th
            s = max(coef[12] + coef[13] * th, 0.0)
            px, py, pz = s * np.cos(psi), s * np.sin(psi), coef[14]
        else:
            px, py, pz = vel[last, 0], vel[last, 1], vel[last, 2]
        ex, ey, ez = vel[h, 0] - px, vel[h, 1] - py, vel[h, 2] - pz
        err += ex * ex + ey * ey + ez * ez
    return err / (3.0 * max(hi - lo, 1))


@numba.njit(cache=True, nogil=True)
def _fit_slot(vel, sight, stamp, n, kind, omegas, trig, allowed, terms, out):  # pragma: no cover - compiled
    """Choose and fit one track's model from its ``n`` samples (oldest first); writes ``out[0:PARAMS]``."""
    holdout, min_samples, turn_window = int(terms[0]), int(terms[1]), int(terms[2])
    improvement, floor, sigmas, young, dt, min_speed = terms[3], terms[4], terms[5], terms[6], terms[7], terms[8]
    out[:] = 0.0
    last = n - 1
    for j in range(3):
        out[1 + j] = vel[last, j]
    if kind == STATIC:  # a static body does not move
        return
    if n < min_samples + holdout:
        out[14] = young
        return
    coef = np.zeros(17)
    coef[15] = dt
    cut = n - holdout  # fit on [0, cut), score on [cut, n)
    best_model = 0
    best_err = _predicted_error(vel, stamp, cut, n, cut - 1, 0, coef, trig)
    turn = np.zeros(5)
    if allowed[2] and _turn_fit(vel, stamp, max(cut - turn_window, 0), cut, cut - 1, dt, min_speed, turn):
        for j in range(5):
            coef[10 + j] = turn[j]
        e = _predicted_error(vel, stamp, cut, n, cut - 1, 2, coef, trig)
        if best_err > floor * floor and e < improvement * best_err:
            best_model, best_err = 2, e
    if allowed[3] and kind != BIRD:
        rate = _pursuit_fit(vel, sight, stamp, max(cut - turn_window, 0), cut, dt, min_speed)
        if rate >= 0.0:
            e = _pursuit_error(vel, sight, stamp, cut, n, cut - 1, rate, dt)
            if best_err > floor * floor and e < improvement * best_err:
                best_model, best_err = 3, e
    sway = np.zeros(11)
    if allowed[1] and kind == BIRD and np.isfinite(_sway_fit(vel, stamp, 0, cut, cut - 1, omegas, trig, dt, sway)):
        for j in range(10):
            coef[j] = sway[j]
        coef[16] = sway[10]
        e = _predicted_error(vel, stamp, cut, n, cut - 1, 1, coef, trig)
        if best_err > floor * floor and e < improvement * best_err:
            best_model, best_err = 1, e
    # refit the chosen model on every sample, relative to the last
    if best_model == 1 and np.isfinite(_sway_fit(vel, stamp, 0, n, last, omegas, trig, dt, sway)):
        out[0] = 1.0
        for j in range(9):
            out[1 + j] = sway[j]
        out[10] = sway[9]
    elif best_model == 2 and _turn_fit(vel, stamp, max(n - turn_window, 0), n, last, dt, min_speed, turn):
        out[0] = 2.0
        s = max(turn[2], 0.0)
        out[1], out[2], out[3] = s * np.cos(turn[0]), s * np.sin(turn[0]), turn[4]
        out[11], out[12] = turn[1], turn[3]
    elif best_model == 3:
        rate = _pursuit_fit(vel, sight, stamp, max(n - turn_window, 0), n, dt, min_speed)
        if rate >= 0.0:
            out[0], out[11] = 3.0, rate
    out[14] = sigmas * np.sqrt(max(best_err, floor * floor))


@numba.njit(cache=True, nogil=True)
def observe_tracks(alive, kind, velocity, ego, position, misses, age, hist_v, hist_s, hist_t, count, pending, params,
                   clock, omegas, trig, allowed, terms):  # pragma: no cover - compiled
    """:meth:`MotionModels.observe` over every slot: push the detected velocities, refit every ``refit_every``
    detections (a young track every step), age the coasting and the models between fits."""
    B, T = alive.shape
    H = hist_v.shape[2]
    refit_every, young_until = int(terms[9]), int(terms[0] + terms[1])
    for b in range(B):
        for t in range(T):
            if not alive[b, t]:
                count[b, t] = 0
                pending[b, t] = 0
                params[b, t, :] = 0.0
                continue
            if age[b, t] == 0:  # a track started this step
                count[b, t] = 0
                pending[b, t] = 0
            if misses[b, t] > 0:  # coasting: the model stays, its last sample one step older
                params[b, t, 13] += terms[7]
                continue
            n = count[b, t]
            if n == H:  # drop the oldest sample
                for h in range(H - 1):
                    hist_t[b, t, h] = hist_t[b, t, h + 1]
                    for j in range(3):
                        hist_v[b, t, h, j] = hist_v[b, t, h + 1, j]
                        hist_s[b, t, h, j] = hist_s[b, t, h + 1, j]
                n -= 1
            hist_t[b, t, n] = clock
            for j in range(3):
                hist_v[b, t, n, j] = velocity[b, t, j]
                hist_s[b, t, n, j] = ego[b, j] - position[b, t, j]  # the line of sight, in the tracker's frame
            count[b, t] = n + 1
            pending[b, t] += 1
            if n + 1 <= young_until or pending[b, t] >= refit_every:
                _fit_slot(hist_v[b, t], hist_s[b, t], hist_t[b, t], n + 1, kind[b, t], omegas, trig, allowed, terms, params[b, t])
                pending[b, t] = 0
            else:  # between fits the model flies on from its last sample, as a coasting one does
                params[b, t, 13] += terms[7]


__all__ = ["CV", "MODELS", "MotionModels", "PARAMS", "PARAM_NAMES", "PURSUIT", "SWAY", "TURN", "body_positions",
           "pursuit_path"]
