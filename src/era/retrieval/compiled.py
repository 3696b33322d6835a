"""ERA's retrieval decision as one compiled pass: encode, search, gate, weigh, filter, fuse, confidence.

:func:`era.retrieval.decide.decide` flies this pass by default (``compiled=True``, as ``ERAController``);
its NumPy stages (``stage_encode`` … ``stage_fuse``, :func:`era.retrieval.confidence.confidence`) are the
definition (``compiled=False``), and fly the backends without a compiled search. The pass gives the
definition's decision bit for bit
(``tests/retrieval/test_compiled.py``, under both dispatches of ``tests/test_portability.py``), because both
compute the same float32 values:

* the latents: each layer's float32 products summed in float64 with the bias, rounded to float32 (the
  kernel in index order, the definition through BLAS's ``dgemm``: a product of float32 values is exact in
  float64, so the orders differ by a few float64 ulps and the float32 roundings agree unless the sum lies
  that close to a float32 rounding boundary), the pooling over events likewise, ``ρ(0)`` subtracted in float32;
* the search: squared L2 in float64 over the float32 latents, summed over the dimension in index order (the
  definition's :func:`era.retrieval.index.exact_distances` the same order), rounded to float32, the top k by
  (distance, bank row), ``-1`` / ``inf`` where fewer exist. The kernel scans itself for a few queries
  (:func:`in_kernel`): every entry of an ``exact`` / ``faiss-flat`` bank, laid out in segments
  dimension-major (:class:`Layout`) so the scan vectorises over a segment's entries and never over a sum;
  for ``ivf`` the lists of the ``nprobe`` nearest centroids (float64 sums rounded to float32, ties by list;
  the definition's :meth:`era.retrieval.index.FaissIndex.probes` sums them as ``‖q‖² + ‖c‖² − 2q·c``, so the
  two may pick another list only where a centroid distance lies within float64 ulps of a float32 rounding
  boundary and that rounding ties two lists at the ``nprobe``-th place). A larger batch is searched by the
  bank's own search (FAISS's candidates re-ranked by those distances) between the kernel's encoder and the
  rest. Other backends (HNSW, PQ, SQ) have no compiled pass and fly the definition;
* weights ``softmax(−d²/τ + log ρ)`` by :func:`era.retrieval.selection._weight_row` (float64, ``math.exp``,
  stored as float32), the definition's own kernel; ΔV in float64 (``‖Ψz‖² − ‖z‖² + 2a·ΓᵀΨz + aᵀΓᵀΓa``, the
  definition's ``Ψz`` through BLAS), rounded to float32, accepted where below 0;
* the fusion, the confidence and the range check are the definition's own kernels
  (:func:`era.retrieval.selection._fuse_rows`, :func:`era.retrieval.confidence._confidence_rows`,
  :func:`era.retrieval.confidence._in_range_rows`), called from inside this one.

**Freshness.** :func:`prepared` makes a :class:`Prepared` once per checkpoint and makes it again when
its encoder, dynamics, calibration, τ, the bank's search index or the bank's ``generation`` (bumped by
every ``add`` / ``replace``) changed. The bank's latents, actions and reliabilities are read live on
every call (views, no copy), so a downweighted reliability is never stale.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numba
import numpy as np

from era.retrieval.confidence import Calibration, _confidence_rows, _in_range_rows
from era.retrieval.config import ERAConfig
from era.retrieval.dynamics import LatentDynamics
from era.retrieval.encoder import EncoderParams
from era.retrieval.index import ExactIndex, FaissIndex
from era.retrieval.selection import _fuse_rows, _weight_row
from era.world.events import Observation

if TYPE_CHECKING:  # annotations only: a checkpoint holds the bank
    from era.retrieval.checkpoint import Checkpoint

#: Search backends with a compiled pass: every entry scanned, or FAISS's IVF-Flat mirrored.
EXACT_KINDS, IVF_KINDS = ("exact", "faiss-flat"), ("ivf",)
#: The scan's layout: segments of entries, dimension-major inside a segment (so the scan vectorises over a
#: segment's entries while each entry's sum over the dimension runs in order, and the widths change no bit):
#: exact banks in segments of this many entries, an IVF list in one segment of its own.
LANES = 64
#: Entries added or replaced since the layout was made are scanned one by one (the same sums) until they are
#: more than this share of the bank (and at least ``EXTRA_MIN``); then the layout is made again.
EXTRA_SHARE, EXTRA_MIN = 1 / 16, 256
#: The kernel scans itself up to this many query-entry distances per call (exact) or this many queries (IVF);
#: a larger batch is searched by the bank's own search between the kernel's encoder and the rest (see :func:`in_kernel`).
KERNEL_SCAN, KERNEL_IVF = 50_000, 4


@dataclass(frozen=True, eq=False)
class Segments:
    """Latents laid out for the scan: segment ``s`` holds entries ``start[s] … start[s+1]-1``, its float32
    latents at ``data[D·start[s]:]`` dimension-major; ``groups`` [G+1] each group's (IVF list's) first segment."""

    data: np.ndarray
    ids: np.ndarray
    """[M] each entry's id (exact: bank row; IVF: FAISS internal id or list; -1: replaced since)."""
    start: np.ndarray
    groups: np.ndarray
    width: int
    """The widest segment."""


def _segments(z: np.ndarray, groups: list[np.ndarray], lanes: int | None, rows: np.ndarray | None = None) -> Segments:
    """``groups`` of ids (their latents ``z[rows[id]]``, ``rows`` None: ``z[id]``), each cut into segments of at most
    ``lanes`` entries (None: one segment per group)."""
    sizes, group_start = [], [0]
    for g in groups:
        step = max(len(g), 1) if lanes is None else lanes
        sizes += [min(step, len(g) - a) for a in range(0, len(g), step)] or [0]
        group_start.append(len(sizes))
    start = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    ids = np.concatenate(groups).astype(np.int64) if groups else np.zeros(0, np.int64)
    lat = z[ids if rows is None else rows[ids]]
    D = z.shape[1]
    data = np.empty(len(ids) * D, np.float32)
    for s in range(len(sizes)):
        a, b = start[s], start[s + 1]
        data[a * D: b * D] = lat[a:b].T.reshape(-1)
    return Segments(data, ids, start, np.asarray(group_start, np.int64), int(max(sizes, default=0)))


@dataclass(frozen=True, eq=False)
class Layout:
    """The bank's search structure as the scan reads it (:class:`Segments` of the entries, IVF's centroids),
    plus the entries changed since it was made (``extra``)."""

    kind: str
    """``exact`` or ``ivf``."""
    index: Any
    """IVF: the :class:`FaissIndex` and its FAISS object it was made from (a rebuild replaces the latter)."""
    faiss_index: Any
    nprobe: int
    """IVF: the lists searched (0: an exact scan)."""
    entries: Segments
    centroids: Segments
    """IVF: the lists' centroids (ids: list numbers; empty for an exact scan)."""
    extra: np.ndarray
    """[E] entries not (or no longer) in the segments (exact: bank rows; IVF: internal ids), scanned one by one ..."""
    extra_list: np.ndarray
    """... [E] and their lists (exact: 0)."""
    generation: int
    """The bank's generation it is current for ..."""
    rows: int
    """... the bank's size when the segments were made, and the ``inserted`` stamps of those rows (exact) ..."""
    inserted: np.ndarray
    sizes: np.ndarray
    """... or (IVF) the inverted lists' sizes then."""


def search_kind(index: Any) -> str | None:
    """``exact``, ``ivf`` or None (no compiled search: the definition flies) for a bank's search index."""
    if isinstance(index, ExactIndex):
        return "exact"
    if isinstance(index, FaissIndex) and index.index is not None:
        if index.kind in EXACT_KINDS:
            return "exact"
        if index.kind in IVF_KINDS:
            return "ivf"
    return None


def _layout(bank: Any) -> Layout | None:
    """A fresh layout of ``bank``'s search index (None: no compiled search for it)."""
    index = bank.search_index
    kind = search_kind(index)
    n, z = len(bank), bank.z
    if kind is None or n == 0:
        return None
    none = np.zeros(0, np.int64)
    if kind == "exact":
        return Layout(kind, None, None, 0, _segments(z, [np.arange(n)], LANES), _segments(z, [], None), none, none,
                      bank.generation, n, bank.inserted.copy(), none)
    import faiss

    ivf = faiss.extract_index_ivf(index.index)
    mapping = index.mapping()
    sizes = _list_sizes(ivf)
    ids = []
    for lst, size in enumerate(sizes):
        got = faiss.rev_swig_ptr(ivf.invlists.get_ids(lst), int(size)).astype(np.int64) if size else none
        ids.append(got[mapping[got] >= 0])  # tombstones are dead for good: left out
    if sum(map(len, ids)) != n:
        raise RuntimeError(f"ivf lists hold {sum(map(len, ids))} live entries, the bank {n}")  # a bug, not an input
    centroids = np.ascontiguousarray(ivf.quantizer.reconstruct_n(0, ivf.nlist), np.float32)
    return Layout(kind, index, index.index, index.nprobe, _segments(z, ids, None, mapping),
                  _segments(centroids, [np.arange(ivf.nlist)], LANES), none, none, bank.generation, n, none, sizes)


def _list_sizes(ivf: Any) -> np.ndarray:
    inv = ivf.invlists
    return np.array([inv.list_size(lst) for lst in range(ivf.nlist)], np.int64)


def current(layout: Layout | None, bank: Any) -> Layout | None:
    """``layout`` made current for ``bank``: itself if nothing changed; the entries added or replaced since
    as ``extra`` while they are few; a fresh layout otherwise (or when the index itself changed)."""
    index = bank.search_index
    kind = search_kind(index)
    if layout is None or kind != layout.kind or len(bank) < layout.rows:
        return _layout(bank)
    if kind == "ivf" and (layout.index is not index or layout.faiss_index is not index.index
                          or layout.nprobe != index.nprobe):
        return _layout(bank)
    if layout.generation == bank.generation:
        return layout
    n = len(bank)
    entries = layout.entries
    if kind == "exact":
        changed = np.flatnonzero(bank.inserted[: layout.rows] != layout.inserted)  # replaced since: stale in the blocks
        extra = np.concatenate([changed, np.arange(layout.rows, n)])
        extra_list = np.zeros(len(extra), np.int64)
        if len(changed):
            entries = replace(entries, ids=entries.ids.copy())
            entries.ids[changed] = -1  # an exact layout holds row r at position r
    else:
        import faiss

        ivf = faiss.extract_index_ivf(index.index)
        sizes = _list_sizes(ivf)
        if (sizes < layout.sizes).any():
            return _layout(bank)
        grown = np.flatnonzero(sizes > layout.sizes)
        parts = [faiss.rev_swig_ptr(ivf.invlists.get_ids(int(lst)), int(sizes[lst]))[layout.sizes[lst]:].astype(np.int64)
                 for lst in grown]
        extra = np.concatenate(parts) if parts else np.zeros(0, np.int64)
        extra_list = np.repeat(grown, sizes[grown] - layout.sizes[grown]).astype(np.int64)
    if len(extra) > max(EXTRA_MIN, EXTRA_SHARE * n):
        return _layout(bank)
    return replace(layout, entries=entries, extra=extra, extra_list=extra_list, generation=bank.generation)


@dataclass(frozen=True, eq=False)
class Prepared:
    """Everything the kernel reads that does not change between decisions, made from a checkpoint by
    :func:`prepare`; the objects it was made from are kept to tell when it no longer fits."""

    encoder: EncoderParams
    dynamics: LatentDynamics
    calibration: Calibration | None
    tau: float
    bank: Any
    layout: Layout
    weights: tuple[np.ndarray, ...]
    """The encoder's arrays in the kernel's order: mean, std (float32), φ₁ (W, b), φ₂, ρ₁, ρ₂ (float64 copies, W as [in, out])."""
    rho_empty: np.ndarray
    """[D] float32 ``ρ(0)``, computed by the kernel's own layers."""
    psi_t: np.ndarray
    """[D,D] float64 Ψᵀ (``p = Ψz`` sums over the rows of Ψᵀ in order) ..."""
    gamma: np.ndarray
    """... [D,3] float64 Γ, and [3,3] float64 ΓᵀΓ:"""
    gram: np.ndarray
    nn: np.ndarray
    """The calibration's sorted nearest-neighbour distances ([0]: no calibration) ..."""
    low: np.ndarray
    """... and its feature ranges ([0,13]: no range check)."""
    high: np.ndarray

    def fits(self, ckpt: Checkpoint) -> bool:
        """Whether its model (encoder, dynamics, calibration, τ, bank) is ``ckpt``'s (the layout is checked apart)."""
        return (self.encoder is ckpt.encoder and self.dynamics is ckpt.dynamics and self.calibration is ckpt.calibration
                and self.tau == ckpt.tau and self.bank is ckpt.bank)


def prepare(ckpt: Checkpoint) -> Prepared | None:
    """The kernel's arrays for ``ckpt`` (None where its bank's index has no compiled search, or is empty)."""
    bank, enc, dyn, cal = ckpt.bank, ckpt.encoder, ckpt.dynamics, ckpt.calibration
    layout = _layout(bank)
    if layout is None:
        return None
    f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
    weights = (f32(enc.norm_mean), f32(enc.norm_std), *enc.float64)
    rho_empty = np.empty(enc.latent_dim, np.float32)
    _rho(np.zeros(enc.rho_w1.shape[0], np.float32), weights[6], weights[7], weights[8], weights[9], rho_empty,
         np.empty(max(enc.rho_w1.shape[1], enc.latent_dim)))
    psi, gamma, gram = dyn.float64
    nn = np.zeros(0) if cal is None else np.ascontiguousarray(cal.nn_distances, np.float64)
    ranged = cal is not None and cal.feature_low is not None
    low = np.ascontiguousarray(cal.feature_low, np.float64) if ranged else np.zeros((0, 13))
    high = np.ascontiguousarray(cal.feature_high, np.float64) if ranged else np.zeros((0, 13))
    return Prepared(enc, dyn, cal, float(ckpt.tau), bank, layout, weights, rho_empty, np.ascontiguousarray(psi.T), gamma,
                    gram, nn, low, high)


def prepared(ckpt: Checkpoint) -> Prepared | None:
    """``ckpt``'s prepared pass (kept on ``ckpt.compiled``), made again when its model changed and its layout
    brought up to date with the bank; None where the bank's index has no compiled search."""
    prep = ckpt.compiled
    if prep is None or not prep.fits(ckpt):
        prep = ckpt.compiled = prepare(ckpt)
        return prep
    layout = current(prep.layout, ckpt.bank)
    if layout is None:
        ckpt.compiled = None
        return None
    if layout is not prep.layout:
        prep = ckpt.compiled = replace(prep, layout=layout)
    return prep


@dataclass(frozen=True)
class Pass:
    """What the compiled pass computed for the engaged rows ([n,...]; the arrays of :class:`era.retrieval.decide.Decision`)."""

    z: np.ndarray  # [n,D] float32
    distances: np.ndarray  # [n,k] float32 squared L2 (inf: missing)
    indices: np.ndarray  # [n,k] int64 (-1: missing)
    weights: np.ndarray  # [n,k] float32
    actions: np.ndarray  # [n,k,3] float32 (a missing candidate's: row 0's, as the definition's)
    reliability: np.ndarray  # [n,k] float32
    gated: np.ndarray  # [n,k] bool
    delta_v: np.ndarray  # [n,k] float32
    accepted: np.ndarray  # [n,k] bool
    forced_nearest: np.ndarray  # [n] bool
    fused: np.ndarray  # [n,3] float64 (0 where no candidate was left)
    cluster: np.ndarray  # [n,k] int64
    chosen: np.ndarray  # [n] int64
    confidence: np.ndarray  # [n] float64 (0 where out of range; zeros without a calibration)
    inside: np.ndarray  # [n] bool: every event inside the calibration's feature ranges


def in_kernel(prep: Prepared, n: int) -> bool:
    """Whether the kernel searches ``n`` queries itself (else the bank's own search, FAISS's candidates re-ranked
    exactly, runs between the encoder and the rest): an exact scan up to ``KERNEL_SCAN`` distances in all, IVF up
    to ``KERNEL_IVF`` queries."""
    lay = prep.layout
    return n * lay.rows <= KERNEL_SCAN if lay.kind == "exact" else n <= KERNEL_IVF


def run(prep: Prepared, cfg: ERAConfig, obs: Observation, rows: np.ndarray) -> Pass:
    """The compiled pass on the engaged ``rows`` of a validated observation."""
    bank, lay = prep.bank, prep.layout
    k = min(cfg.k, len(bank))
    floor = float(np.float32(cfg.reliability_floor)) if cfg.reliability_floor > 0 else -1.0  # as NumPy compares float32
    idmap = lay.index.rows if lay.kind == "ivf" and lay.index.rows is not None else _IDENTITY
    events, mask = np.ascontiguousarray(obs.events, np.float64), np.ascontiguousarray(obs.mask, np.bool_)
    rows = np.ascontiguousarray(rows, np.int64)
    n = len(rows)
    search = in_kernel(prep, n)
    z = np.zeros((n, prep.rho_empty.shape[0]), np.float32)
    top_d, top_i = np.empty((n, k), np.float32), np.empty((n, k), np.int64)
    if not search:
        _encode_rows(events, mask, rows, *prep.weights, prep.rho_empty, z)
        top_d, top_i = bank.search(z, k)
    out = _decide_rows(events, mask, rows, *prep.weights, prep.rho_empty, bank.z, bank.action,
                       bank.reliability, *_segment_args(lay.entries), *_segment_args(lay.centroids),
                       lay.nprobe, lay.extra, lay.extra_list, idmap, prep.psi_t, prep.gamma, prep.gram, k, prep.tau, floor,
                       cfg.stability_filter, cfg.cws, float(cfg.cws_threshold), prep.nn, prep.low, prep.high,
                       z, top_d, top_i, search)
    return Pass(z, top_d, top_i, *out)


_IDENTITY = np.zeros(0, np.int64)  # an empty id -> row map: internal ids are bank rows


def _segment_args(seg: Segments) -> tuple[Any, ...]:
    return seg.data, seg.ids, seg.start, seg.groups, seg.width


# -- the kernel ------------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True, fastmath={"contract"})
def _layer(x, w, b, out, relu, acc):  # pragma: no cover - compiled
    """``out = x @ w + b`` (ReLU'd) of float32 ``x``: float64 ``w`` [in,out], ``b``, each output's products summed in
    float64 over the inputs in order (a zero input adds nothing and is skipped), plus the bias, rounded to float32.
    (A product of two float32 values is exact in float64, so a fused multiply-add rounds as the add alone would:
    contracting them leaves the same bits.)"""
    n_in, n_out = w.shape
    for o in range(n_out):
        acc[o] = 0.0
    for i in range(n_in):
        xi = np.float64(x[i])
        if xi == 0.0:
            continue
        for o in range(n_out):
            acc[o] += xi * w[i, o]
    for o in range(n_out):
        v = np.float32(acc[o] + b[o])
        out[o] = v if (v > 0.0 or not relu) else np.float32(0.0)


@numba.njit(cache=True, nogil=True)
def _rho(pooled, w1, b1, w2, b2, out, acc):  # pragma: no cover - compiled
    hidden = np.empty(w1.shape[1], np.float32)
    _layer(pooled, w1, b1, hidden, True, acc)
    _layer(hidden, w2, b2, out, False, acc)


@numba.njit(cache=True, nogil=True)
def _encode_rows(events, mask, rows, mean, std, w1, b1, w2, b2, rw1, rb1, rw2, rb2, rho_empty, z):  # pragma: no cover
    """The latents ``z`` [n,D] of the engaged ``rows``: φ on each event, the float64 sum over the events rounded to
    float32, ρ, minus ρ(0) (in float32)."""
    K = mask.shape[1]
    F = mean.shape[0]
    D = rw2.shape[1]
    x = np.empty(F, np.float32)
    h1 = np.empty(w1.shape[1], np.float32)
    h2 = np.empty(w2.shape[1], np.float32)
    pooled = np.empty(w2.shape[1], np.float32)
    sums = np.empty(w2.shape[1])
    acc = np.empty(max(w1.shape[1], w2.shape[1], rw1.shape[1], D))
    zr = np.empty(D, np.float32)
    for j in range(rows.shape[0]):
        b = rows[j]
        for o in range(sums.shape[0]):
            sums[o] = 0.0
        for e in range(K):
            if not mask[b, e]:
                continue
            for f in range(F):
                x[f] = (np.float32(events[b, e, f]) - mean[f]) / std[f]
            _layer(x, w1, b1, h1, True, acc)
            _layer(h1, w2, b2, h2, True, acc)
            for o in range(sums.shape[0]):
                sums[o] += np.float64(h2[o])
        for o in range(sums.shape[0]):
            pooled[o] = np.float32(sums[o])
        _rho(pooled, rw1, rb1, rw2, rb2, zr, acc)
        for d in range(D):
            z[j, d] = zr[d] - rho_empty[d]


@numba.njit(cache=True, nogil=True)
def _scan(data, ids, start, s0, s1, q, acc, idmap, top_d, top_i, k):  # pragma: no cover - compiled
    """Offer every entry of segments ``s0 … s1-1`` (squared L2 to ``q`` in float64, summed over the dimension in
    order, rounded to float32) to the top-k, by bank row (ids through ``idmap`` where it is not empty)."""
    D = q.shape[0]
    for s in range(s0, s1):
        a = start[s]
        w = start[s + 1] - a
        for lane in range(w):
            acc[lane] = 0.0
        for d in range(D):
            qd = q[d]
            row = data[a * D + d * w: a * D + (d + 1) * w]  # one dimension of the segment's entries, side by side
            for lane in range(w):  # (through a view of its own, this loop vectorises)
                t = row[lane] - qd
                acc[lane] += t * t
        for lane in range(w):
            i = ids[a + lane]
            if i < 0:
                continue
            r = idmap[i] if idmap.shape[0] else i
            if r >= 0:
                _offer(np.float64(np.float32(acc[lane])), r, top_d, top_i, k)


@numba.njit(cache=True, nogil=True)
def _sq_distance(z, r, q):  # pragma: no cover - compiled
    """``‖z[r] − q‖²`` in float64 summed over the dimension in order: a block's sum for one entry."""
    s = 0.0
    for d in range(q.shape[0]):
        t = z[r, d] - q[d]
        s += t * t
    return s


@numba.njit(cache=True, nogil=True)
def _before(d1, r1, d2, r2):  # pragma: no cover - compiled
    """Whether candidate (d1, r1) ranks before (d2, r2): nearer, or as near and of a lower row; any before an empty slot."""
    return r2 < 0 or d1 < d2 or (d1 == d2 and r1 < r2)


@numba.njit(cache=True, nogil=True)
def _offer(dist, row, top_d, top_i, k):  # pragma: no cover - compiled
    """Insert (dist, row) into the ranked top-k lists if it ranks before their last."""
    if not _before(dist, row, top_d[k - 1], top_i[k - 1]):
        return
    p = k - 1
    while p > 0 and _before(dist, row, top_d[p - 1], top_i[p - 1]):
        top_d[p] = top_d[p - 1]
        top_i[p] = top_i[p - 1]
        p -= 1
    top_d[p] = dist
    top_i[p] = row


@numba.njit(cache=True, nogil=True)
def _search(bank_z, q, data, ids, start, groups, width, c_data, c_ids, c_start, c_groups, c_width, nprobe, extra,
            extra_list, idmap, k, top_d, top_i, probe_d, probe_i, probed, acc):  # pragma: no cover - compiled
    """Top-k bank rows nearest ``q`` [D] (float32-rounded squared L2, ties by row): every entry, or (``nprobe > 0``)
    the entries of the ``nprobe`` lists whose centroids are nearest (ties by list), as FAISS's IVF-Flat."""
    for c in range(k):
        top_d[c] = np.inf
        top_i[c] = -1
    if nprobe == 0:
        _scan(data, ids, start, 0, start.shape[0] - 1, q, acc, idmap, top_d, top_i, k)
        for e in range(extra.shape[0]):
            _offer(np.float64(np.float32(_sq_distance(bank_z, extra[e], q))), extra[e], top_d, top_i, k)
        return
    for c in range(nprobe):
        probe_d[c] = np.inf
        probe_i[c] = -1
    _scan(c_data, c_ids, c_start, 0, c_start.shape[0] - 1, q, acc, _IDENTITY_K, probe_d, probe_i, nprobe)
    for c in range(nprobe):
        lst = probe_i[c]
        if lst >= 0:
            probed[lst] = True
            _scan(data, ids, start, groups[lst], groups[lst + 1], q, acc, idmap, top_d, top_i, k)
    for e in range(extra.shape[0]):
        if probed[extra_list[e]]:
            r = idmap[extra[e]] if idmap.shape[0] else extra[e]
            if r >= 0:
                _offer(np.float64(np.float32(_sq_distance(bank_z, r, q))), r, top_d, top_i, k)
    for c in range(nprobe):
        if probe_i[c] >= 0:
            probed[probe_i[c]] = False


_IDENTITY_K = np.zeros(0, np.int64)  # the kernel's empty id map (a global array is a compile-time constant)


@numba.njit(cache=True, nogil=True)
def _decide_rows(events, mask, rows, mean, std, w1, b1, w2, b2, rw1, rb1, rw2, rb2, rho_empty, bank_z, bank_action,
                 bank_rel, data, ids, start, groups, width, c_data, c_ids, c_start, c_groups, c_width, nprobe, extra,
                 extra_list, idmap, psi_t, gamma, gram, k, tau, floor, use_filter, use_cws, cws_threshold, nn, low,
                 high, z, dist, idx, search):  # pragma: no cover - compiled
    """The engaged ``rows`` of ``events`` [B,K,13] / ``mask`` [B,K] through encoder and search (``search``: into
    ``z``, ``dist``, ``idx``; else those hold the latents and the bank's top k already), gate, weights, ΔV, filter,
    fusion, confidence and range check: the fields of :class:`Pass` after ``indices``, in order."""
    n = rows.shape[0]
    K = mask.shape[1]
    D = rw2.shape[1]
    weights = np.zeros((n, k), np.float32)
    actions = np.empty((n, k, 3), np.float32)
    rel = np.empty((n, k), np.float32)
    gated = np.zeros((n, k), np.bool_)
    dv = np.empty((n, k), np.float32)
    accepted = np.zeros((n, k), np.bool_)
    forced = np.zeros(n, np.bool_)
    fused = np.zeros((n, 3))
    cluster = np.full((n, k), -1, np.int64)
    chosen = np.full(n, -1, np.int64)
    conf = np.zeros(n)
    inside = np.ones(n, np.bool_)
    live = np.zeros(n, np.bool_)

    q = np.empty(D)
    p = np.empty(D)
    top_d = np.empty(k)
    top_i = np.empty(k, np.int64)
    probe_d = np.empty(max(nprobe, 1))
    probe_i = np.empty(max(nprobe, 1), np.int64)
    probed = np.zeros(max(c_ids.shape[0], 1), np.bool_)
    acc = np.empty(max(width, c_width, 1))
    logits = np.empty(k)
    wd = np.empty(k)
    wr = np.empty(k)
    if search:
        _encode_rows(events, mask, rows, mean, std, w1, b1, w2, b2, rw1, rb1, rw2, rb2, rho_empty, z)
    for j in range(n):
        for d in range(D):
            q[d] = z[j, d]
        # the search, the gate and the weights softmax(−d²/τ + log ρ) over the candidates left (the definition's kernel)
        if search:
            _search(bank_z, q, data, ids, start, groups, width, c_data, c_ids, c_start, c_groups, c_width, nprobe,
                    extra, extra_list, idmap, k, top_d, top_i, probe_d, probe_i, probed, acc)
            for c in range(k):
                idx[j, c] = top_i[c]
                dist[j, c] = np.float32(top_d[c]) if top_i[c] >= 0 else np.float32(np.inf)
        for c in range(k):
            i = idx[j, c]
            s = max(i, 0)  # a missing candidate carries row 0's action and reliability, as the definition's
            rel[j, c] = bank_rel[s]
            for a in range(3):
                actions[j, c, a] = bank_action[s, a]
            gated[j, c] = i >= 0 and np.float64(rel[j, c]) < floor
            wd[c] = np.float64(dist[j, c]) if (i >= 0 and not gated[j, c]) else np.inf
            wr[c] = np.float64(rel[j, c])
        _weight_row(wd, wr, tau, logits, weights[j])
        # ΔV = ‖Ψz‖² − ‖z‖² + a·(2ΓᵀΨz + ΓᵀΓa) and the stability filter
        for o in range(D):
            p[o] = 0.0
        for i in range(D):
            qi = q[i]
            for o in range(D):
                p[o] += qi * psi_t[i, o]
        pp = 0.0
        zz = 0.0
        for o in range(D):
            pp += p[o] * p[o]
            zz += q[o] * q[o]
        u0 = u1 = u2 = 0.0
        for o in range(D):
            u0 += p[o] * gamma[o, 0]
            u1 += p[o] * gamma[o, 1]
            u2 += p[o] * gamma[o, 2]
        base = pp - zz
        n_valid = 0
        first_valid = -1
        for c in range(k):
            a0, a1, a2 = np.float64(actions[j, c, 0]), np.float64(actions[j, c, 1]), np.float64(actions[j, c, 2])
            t0 = 2.0 * u0 + (a0 * gram[0, 0] + a1 * gram[1, 0] + a2 * gram[2, 0])
            t1 = 2.0 * u1 + (a0 * gram[0, 1] + a1 * gram[1, 1] + a2 * gram[2, 1])
            t2 = 2.0 * u2 + (a0 * gram[0, 2] + a1 * gram[1, 2] + a2 * gram[2, 2])
            dv[j, c] = np.float32(base + (a0 * t0 + a1 * t1 + a2 * t2))
            if idx[j, c] >= 0 and not gated[j, c]:
                n_valid += 1
                if first_valid < 0:
                    first_valid = c
                accepted[j, c] = (dv[j, c] < 0.0) if use_filter else True
        if n_valid > 0:
            live[j] = True
            n_acc = 0
            for c in range(k):
                n_acc += accepted[j, c]
            if n_acc == 0:
                accepted[j, first_valid] = True
                forced[j] = True
    # the fusion (the definition's kernel) over the rows with a candidate left
    n_live = 0
    for j in range(n):
        n_live += live[j]
    if n_live > 0:
        la = np.empty((n_live, k, 3))
        lw = np.empty((n_live, k))
        lacc = np.empty((n_live, k), np.bool_)
        lout = np.empty((n_live, 3))
        lcl = np.empty((n_live, k), np.int64)
        lch = np.empty(n_live, np.int64)
        m = 0
        for j in range(n):
            if live[j]:
                for c in range(k):
                    lw[m, c] = weights[j, c]
                    lacc[m, c] = accepted[j, c]
                    for a in range(3):
                        la[m, c, a] = actions[j, c, a]
                m += 1
        _fuse_rows(la, lw, lacc, use_cws, cws_threshold, lout, lcl, lch)
        m = 0
        for j in range(n):
            if live[j]:
                for a in range(3):
                    fused[j, a] = lout[m, a]
                for c in range(k):
                    cluster[j, c] = lcl[m, c]
                chosen[j] = lch[m]
                m += 1
    # the confidence and the range check (the definition's kernels)
    if nn.shape[0] > 0:
        d64 = np.empty((n, k))
        r64 = np.empty((n, k))
        w64 = np.empty((n, k))
        found = np.empty((n, k), np.bool_)
        for j in range(n):
            for c in range(k):
                d64[j, c] = dist[j, c]
                r64[j, c] = rel[j, c]
                w64[j, c] = weights[j, c]
                found[j, c] = idx[j, c] >= 0
        _confidence_rows(d64, r64, w64, accepted, cluster, chosen, found, nn, conf)
        if low.shape[0] > 0:
            ev = np.empty((n, K, events.shape[2]))
            mk = np.empty((n, K), np.bool_)
            for j in range(n):
                for e in range(K):
                    mk[j, e] = mask[rows[j], e]
                    for f in range(events.shape[2]):
                        ev[j, e, f] = events[rows[j], e, f]
            _in_range_rows(ev, mk, low, high, inside)
            for j in range(n):
                if not inside[j]:
                    conf[j] = 0.0
    return weights, actions, rel, gated, dv, accepted, forced, fused, cluster, chosen, conf, inside
