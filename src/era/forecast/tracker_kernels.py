"""The tracker's compiled step: :meth:`era.forecast.tracker.Tracker.step` in one pass over environments,
track slots and detections, allocating no array per row.

:func:`tracker_step` computes what :meth:`~era.forecast.tracker.Tracker.step_numpy` computes, operation
for operation: the prediction, the gate, the association, the Kalman update, the life rules, the new
tracks, the ground's memory and the sorted filtered list. Every sum is written in the NumPy step's order
(a 3-vector's squared norm ``(x² + y²) + z²``, a 2×2 product ``a[i,0]·b[0,j] + a[i,1]·b[1,j]``), and
no kernel is compiled with fast-math, so LLVM keeps that order whatever CPU it targets: the two steps
agree bit for bit, on every dispatch.

The association of a row where a track or a detection has a choice of partners is
:func:`assignment`, the minimum-cost rectangular assignment that ``scipy.optimize.linear_sum_assignment``
solves, made the same way (the same algorithm, the same arithmetic and the same choice between equal
costs), so that its pairs are scipy's, ties included.
"""

from __future__ import annotations

import numba
import numpy as np

#: Layout of :func:`tracker_step`'s ``terms`` (:func:`era.forecast.tracker.kernel_terms` fills it).
DT, LATENCY_DT, PREDICT_P01, PREDICT_P11, Q00, Q01, Q11 = 0, 1, 2, 3, 4, 5, 6
POSITION_NOISE, POSITION_NOISE_PER_M, VELOCITY_NOISE, VELOCITY_NOISE_PER_M = 7, 8, 9, 10
GATE, GATE_SIGMAS, RADIUS_GROWTH, UNSEEN_DEPTH, MAX_MAGNITUDE = 11, 12, 13, 14, 15
N_TERMS = 16


@numba.njit(cache=True, nogil=True)
def assignment(cost):  # pragma: no cover - compiled
    """Each row's column in the assignment of the rows of ``cost`` [n,m] (``n <= m``, finite) to distinct
    columns of least summed cost: ``linear_sum_assignment``'s answer, ties included.

    The shortest augmenting path of D. F. Crouse (IEEE Trans. Aerosp. Electron. Syst. 52(4), 2016,
    pp. 1685-1686), as scipy runs it (checked against the installed scipy, ties included, by
    tests/forecast/test_tracker_compiled.py): one augmenting path per row in turn, the unvisited columns
    kept in a list that starts from the last column and fills a taken place with its own last entry,
    of equally short paths the one that reaches a free column, the reduced costs summed
    ``((reach + c) − u) − v``."""
    n, m = cost.shape
    work = _work(max(n, m))
    _assign(cost, n, m, work)
    return work[4][:n].copy()


@numba.njit(cache=True, nogil=True)
def _work(size):  # pragma: no cover - compiled
    """Scratch of :func:`_assign` and :func:`_ambiguous_pairs` for up to ``size`` rows and columns."""
    return (np.empty(size), np.empty(size), np.empty(size), np.empty(size, np.int64), np.empty(size, np.int64),
            np.empty(size, np.int64), np.empty(size, np.bool_), np.empty(size, np.bool_), np.empty(size, np.int64),
            np.empty(size, np.int64), np.empty(size, np.int64), np.empty((size, size)))


@numba.njit(cache=True, nogil=True)
def _assign(c, n, m, work):  # pragma: no cover - compiled
    """:func:`assignment` of ``c[:n, :m]``, each row's column left in ``work[4][:n]``."""
    u, v, shortest, path, col_of, row_of, row_seen, col_seen, todo = work[:9]
    for i in range(n):
        u[i] = 0.0
        col_of[i] = -1
    for j in range(m):
        v[j] = 0.0
        path[j] = -1
        row_of[j] = -1
    for start in range(n):
        for j in range(m):
            todo[j] = m - 1 - j
            shortest[j] = np.inf
            col_seen[j] = False
        for i in range(n):
            row_seen[i] = False
        left = m
        reach = 0.0
        i = start
        sink = -1
        while sink == -1:  # grow the tree of shortest paths from `start` until one reaches a free column
            at = -1
            lowest = np.inf
            row_seen[i] = True
            for it in range(left):
                j = todo[it]
                r = reach + c[i, j] - u[i] - v[j]
                if r < shortest[j]:
                    path[j] = i
                    shortest[j] = r
                if shortest[j] < lowest or (shortest[j] == lowest and row_of[j] == -1):
                    lowest = shortest[j]
                    at = it
            reach = lowest
            j = todo[at]
            if row_of[j] == -1:
                sink = j
            else:
                i = row_of[j]
            col_seen[j] = True
            left -= 1
            todo[at] = todo[left]
        u[start] += reach  # the dual potentials
        for i in range(n):
            if row_seen[i] and i != start:
                u[i] += reach - shortest[col_of[i]]
        for j in range(m):
            if col_seen[j]:
                v[j] -= reach - shortest[j]
        j = sink  # flip the path
        while True:
            i = path[j]
            row_of[j] = i
            col_of[i], j = j, col_of[i]
            if i == start:
                break


@numba.njit(cache=True, nogil=True)
def _ambiguous_pairs(allowed, d2, per_track, per_det, pair_t, pair_d, work):  # pragma: no cover - compiled
    """:func:`era.forecast.tracker.gated_pairs` on one row with a choice to make: the tracks and detections
    with a partner, forbidden pairs at twice the dearest allowed cost plus one, assigned; the allowed pairs
    kept in ``pair_t``, ``pair_d``; returns how many."""
    T, K = allowed.shape
    ti, di, cost = work[9], work[10], work[11]
    nt = 0
    for t in range(T):
        if per_track[t] > 0:
            ti[nt] = t
            nt += 1
    nd = 0
    for k in range(K):
        if per_det[k] > 0:
            di[nd] = k
            nd += 1
    dearest = -np.inf
    for a in range(nt):
        for e in range(nd):
            if allowed[ti[a], di[e]] and d2[ti[a], di[e]] > dearest:
                dearest = d2[ti[a], di[e]]
    big = dearest * 2.0 + 1.0
    wide = nt <= nd  # a tall matrix is assigned transposed, as scipy does
    for a in range(nt):
        for e in range(nd):
            x = d2[ti[a], di[e]] if allowed[ti[a], di[e]] else big
            if wide:
                cost[a, e] = x
            else:
                cost[e, a] = x
    rows = nt if wide else nd
    _assign(cost, rows, nd if wide else nt, work)
    col = work[4]
    n = 0
    for r in range(rows):
        t, k = (ti[r], di[col[r]]) if wide else (ti[col[r]], di[r])
        if allowed[t, k]:
            pair_t[n], pair_d[n] = t, k
            n += 1
    return n


@numba.njit(cache=True, nogil=True)
def _kalman_update(position, velocity, cov, b, t, zp, zv, r_pos, r_vel):  # pragma: no cover - compiled
    """:func:`era.forecast.tracker.update` of slot ``(b, t)`` in place, its products in the same order."""
    p00, p01, p10, p11 = cov[b, t, 0, 0], cov[b, t, 0, 1], cov[b, t, 1, 0], cov[b, t, 1, 1]
    rp, rv = r_pos * r_pos, r_vel * r_vel
    s00, s11 = p00 + rp, p11 + rv
    det = s00 * s11 - p01 * p10
    i00, i01, i10, i11 = s11 / det, -p01 / det, -p10 / det, s00 / det
    k00, k01 = p00 * i00 + p01 * i10, p00 * i01 + p01 * i11  # the gain P·S⁻¹
    k10, k11 = p10 * i00 + p11 * i10, p10 * i01 + p11 * i11
    for j in range(3):
        ip, iv = zp[j] - position[b, t, j], zv[j] - velocity[b, t, j]
        position[b, t, j] = position[b, t, j] + (k00 * ip + k01 * iv)
        velocity[b, t, j] = velocity[b, t, j] + (k10 * ip + k11 * iv)
    a00, a01, a10, a11 = 1.0 - k00, 0.0 - k01, 0.0 - k10, 1.0 - k11  # I − K
    m00, m01 = a00 * p00 + a01 * p10, a00 * p01 + a01 * p11  # (I − K)·P
    m10, m11 = a10 * p00 + a11 * p10, a10 * p01 + a11 * p11
    g00, g01 = k00 * rp + k01 * 0.0, k00 * 0.0 + k01 * rv  # K·R
    g10, g11 = k10 * rp + k11 * 0.0, k10 * 0.0 + k11 * rv
    cov[b, t, 0, 0] = (m00 * a00 + m01 * a01) + (g00 * k00 + g01 * k01)
    cov[b, t, 0, 1] = (m00 * a10 + m01 * a11) + (g00 * k10 + g01 * k11)
    cov[b, t, 1, 0] = (m10 * a00 + m11 * a01) + (g10 * k00 + g11 * k01)
    cov[b, t, 1, 1] = (m10 * a10 + m11 * a11) + (g10 * k10 + g11 * k11)


@numba.njit(cache=True, nogil=True)
def tracker_step(events, mask, ego_vel, goal, ego, alive, kind, position, velocity, cov, hits, misses, age,
                 ground, terms, confirm_hits, coast_steps, started, remember_ground):  # pragma: no cover - compiled
    """One step of every environment: the state arrays (``ego`` ... ``ground``, the tracker's own) updated
    in place; returns the filtered list ``(events, mask, uncertainty, track, coasting)`` and whether every
    value of it is finite and within ``MAX_MAGNITUDE`` (what ``make_observation`` would check; the
    padding is zero and the type codes legal by construction)."""
    dt, lat_dt = terms[DT], terms[LATENCY_DT]
    c01, c11, q00, q01, q11 = terms[PREDICT_P01], terms[PREDICT_P11], terms[Q00], terms[Q01], terms[Q11]
    pn, pnm, vn, vnm = terms[POSITION_NOISE], terms[POSITION_NOISE_PER_M], terms[VELOCITY_NOISE], terms[VELOCITY_NOISE_PER_M]
    gate0, sigmas, growth, unseen, limit = terms[GATE], terms[GATE_SIGMAS], terms[RADIUS_GROWTH], terms[UNSEEN_DEPTH], \
        terms[MAX_MAGNITUDE]
    B, K = events.shape[0], events.shape[1]
    T = alive.shape[1]
    zp = np.empty((K, 3))
    zv = np.empty((K, 3))
    rp = np.empty(K)
    rv = np.empty(K)
    body = np.empty(K, np.bool_)
    code = np.empty(K, np.int8)
    bodies = np.empty(K, np.int64)
    live = np.empty(T, np.int64)
    scratch = _work(max(T, K))
    allowed = np.zeros((T, K), np.bool_)
    d2 = np.zeros((T, K))
    per_track = np.empty(T, np.int64)
    per_det = np.empty(K, np.int64)
    pair_t = np.empty(T, np.int64)
    pair_d = np.empty(T, np.int64)
    seen = np.empty(T, np.bool_)
    taken = np.empty(K, np.bool_)
    untracked = np.empty(K, np.bool_)
    N = T + K + 1  # the rows a list may take: the slots, the events, a remembered ground
    order = np.empty((B, N), np.int64)
    count = np.zeros(B, np.int64)
    dist = np.empty(N)
    depth = np.empty(B)
    ok = True
    for b in range(B):
        ex, ey, ez = ego_vel[b, 0], ego_vel[b, 1], ego_vel[b, 2]
        ok = ok and abs(ex) <= limit and abs(ey) <= limit and abs(ez) <= limit
        ok = ok and abs(goal[b, 0]) <= limit and abs(goal[b, 1]) <= limit and abs(goal[b, 2]) <= limit
        if started:  # predict: the frame moves with the ego, every slot (free ones too, as on arrays) at constant velocity
            ego[b, 0] = ego[b, 0] + ex * dt
            ego[b, 1] = ego[b, 1] + ey * dt
            ego[b, 2] = ego[b, 2] + ez * dt
            for t in range(T):
                p00, p01, p11 = cov[b, t, 0, 0], cov[b, t, 0, 1], cov[b, t, 1, 1]
                cov[b, t, 0, 0] = p00 + c01 * p01 + c11 * p11 + q00
                n01 = p01 + dt * p11 + q01
                cov[b, t, 0, 1] = n01
                cov[b, t, 1, 0] = n01
                cov[b, t, 1, 1] = p11 + q11
                for j in range(3):
                    position[b, t, j] = position[b, t, j] + velocity[b, t, j] * dt
        for t in range(T):
            if alive[b, t]:
                age[b, t] += 1
        # the ground's event is the plane's point below the ego: remember where it is (a sum in turn, NumPy's
        # whatever its order wherever a list holds at most one ground event, as the world's lists do)
        zsum = 0.0
        listed = False
        for k in range(K):
            x = 0.0
            if mask[b, k] and events[b, k, 0] == 3.0:
                x = events[b, k, 3]
                listed = True
            zsum = x if k == 0 else zsum + x
        if listed:
            ground[b] = ego[b, 2] + zsum
        # the detections, advanced by the latency, and their noise
        n_body = 0
        for k in range(K):
            body[k] = mask[b, k] and events[b, k, 0] < 3.0
            code[k] = np.int8(events[b, k, 0])
            if body[k]:
                bodies[n_body] = k
                n_body += 1
                px, py, pz = events[b, k, 1], events[b, k, 2], events[b, k, 3]
                rng = np.sqrt(px * px + py * py + pz * pz)
                zv[k, 0] = events[b, k, 4] + ex
                zv[k, 1] = events[b, k, 5] + ey
                zv[k, 2] = events[b, k, 6] + ez
                zp[k, 0] = ego[b, 0] + px + zv[k, 0] * lat_dt
                zp[k, 1] = ego[b, 1] + py + zv[k, 1] * lat_dt
                zp[k, 2] = ego[b, 2] + pz + zv[k, 2] * lat_dt
                rp[k] = pn + pnm * rng
                rv[k] = vn + vnm * rng
        # the gate: same type, inside the distance that widens with the predicted and measured spread
        n_live = 0
        for t in range(T):
            per_track[t] = 0
            if alive[b, t]:
                live[n_live] = t
                n_live += 1
        for k in range(K):
            per_det[k] = 0
        for a in range(n_live):
            t = live[a]
            for e in range(n_body):
                k = bodies[e]
                allowed[t, k] = False
                if code[k] == kind[b, t]:
                    dx = position[b, t, 0] - zp[k, 0]
                    dy = position[b, t, 1] - zp[k, 1]
                    dz = position[b, t, 2] - zp[k, 2]
                    dd = dx * dx + dy * dy + dz * dz
                    g = max(gate0, sigmas * np.sqrt(cov[b, t, 0, 0] + rp[k] * rp[k]))
                    d2[t, k] = dd
                    if dd <= g * g:
                        allowed[t, k] = True
                        per_track[t] += 1
                        per_det[k] += 1
        ambiguous = False
        for t in range(T):
            ambiguous = ambiguous or per_track[t] > 1
        for k in range(K):
            ambiguous = ambiguous or per_det[k] > 1
        n_pairs = 0
        if ambiguous:  # (allowed is read where a slot is live and an event a detection: set there)
            n_pairs = _ambiguous_pairs(allowed, d2, per_track, per_det, pair_t, pair_d, scratch)
        else:
            for a in range(n_live):
                t = live[a]
                if per_track[t]:
                    for e in range(n_body):
                        if allowed[t, bodies[e]]:
                            pair_t[n_pairs], pair_d[n_pairs] = t, bodies[e]
                            n_pairs += 1
        for t in range(T):
            seen[t] = False
        for k in range(K):
            taken[k] = False
        for p in range(n_pairs):
            t, k = pair_t[p], pair_d[p]
            seen[t] = True
            taken[k] = True
            _kalman_update(position, velocity, cov, b, t, zp[k], zv[k], rp[k], rv[k])
        # the life rules: a tentative track that missed is dropped, a confirmed one coasts its steps
        for t in range(T):
            if seen[t]:
                hits[b, t] += 1
                misses[b, t] = 0
            elif alive[b, t]:
                misses[b, t] += 1
            alive[b, t] = alive[b, t] and (seen[t] or (hits[b, t] >= confirm_hits and misses[b, t] <= coast_steps))
        # a track on every detection no track took, in the row's free slots in turn
        slot = 0
        for k in range(K):
            untracked[k] = False
            if body[k] and not taken[k]:
                while slot < T and alive[b, slot]:
                    slot += 1
                if slot == T:
                    untracked[k] = True
                    continue
                alive[b, slot] = True
                kind[b, slot] = np.int8(events[b, k, 0])
                for j in range(3):
                    position[b, slot, j] = zp[k, j]
                    velocity[b, slot, j] = zv[k, j]
                cov[b, slot, 0, 0] = rp[k] * rp[k]
                cov[b, slot, 0, 1] = 0.0
                cov[b, slot, 1, 0] = 0.0
                cov[b, slot, 1, 1] = rv[k] * rv[k]
                hits[b, slot], misses[b, slot], age[b, slot] = 1, 0, 0
        # the list: live tracks, planes and untracked detections as listed, a remembered ground; nearest first
        depth[b] = unseen if np.isnan(ground[b]) else ego[b, 2] - ground[b]
        n = 0
        for r in range(N):
            if r < T:
                if not alive[b, r]:
                    continue
                x, y, z = position[b, r, 0] - ego[b, 0], position[b, r, 1] - ego[b, 1], position[b, r, 2] - ego[b, 2]
                d = np.sqrt(x * x + y * y + z * z)
            elif r < T + K:
                k = r - T
                if not (mask[b, k] and (events[b, k, 0] >= 3.0 or untracked[k])):
                    continue
                if events[b, k, 0] >= 3.0:
                    d = abs(events[b, k, 3])
                else:
                    x, y, z = events[b, k, 1], events[b, k, 2], events[b, k, 3]
                    d = np.sqrt(x * x + y * y + z * z)
            else:
                if not remember_ground or listed:
                    continue
                d = abs(-depth[b])
            i = n  # insertion, after every row as near: the stable order
            while i > 0 and dist[i - 1] > d:
                dist[i] = dist[i - 1]
                order[b, i] = order[b, i - 1]
                i -= 1
            dist[i] = d
            order[b, i] = r
            n += 1
        count[b] = n
    width = 0
    for b in range(B):
        width = max(width, count[b])
    out = np.zeros((B, width, 13))
    kept = np.zeros((B, width), np.bool_)
    radius = np.zeros((B, width))
    track = np.full((B, width), -1, np.int64)
    coasting = np.zeros((B, width), np.bool_)
    for b in range(B):
        for i in range(count[b]):
            r = order[b, i]
            kept[b, i] = True
            if r < T:
                out[b, i, 0] = kind[b, r]
                for j in range(3):
                    out[b, i, 1 + j] = position[b, r, j] - ego[b, j]
                    out[b, i, 4 + j] = velocity[b, r, j] - ego_vel[b, j]
                    out[b, i, 7 + j] = ego_vel[b, j]
                    out[b, i, 10 + j] = goal[b, j]
                radius[b, i] = misses[b, r] * growth
                track[b, i] = r
                coasting[b, i] = misses[b, r] > 0
            elif r < T + K:
                for j in range(13):
                    out[b, i, j] = events[b, r - T, j]
            else:
                out[b, i, 0] = 3.0
                out[b, i, 3] = -depth[b]
                for j in range(3):
                    out[b, i, 4 + j] = -ego_vel[b, j]
                    out[b, i, 7 + j] = ego_vel[b, j]
                    out[b, i, 10 + j] = goal[b, j]
            for j in range(13):
                ok = ok and abs(out[b, i, j]) <= limit
    return out, kept, radius, track, coasting, ok
