"""Uncertainty over episodes: bootstrap intervals of pooled rates, and paired verdicts.

Every rate of a result row is a pooled ratio over the block's episodes, ``Σ num_i / Σ den_i``
(:func:`era.eval.metrics.rate_terms` says what ``num`` and ``den`` are for each rate): the
per-step rates pool engaged steps, the per-flight rates count episodes (``den_i = 1``). The
episode is the unit of resampling: a bootstrap resample draws whole episodes with replacement
and recomputes the pooled ratio, so the interval carries the variation between encounters,
not only between steps (the steps of one episode are far from independent).

The interval is the BCa (bias-corrected and accelerated) bootstrap of
:func:`scipy.stats.bootstrap`. On synthetic blocks with a known rate (episodes with random
engaged counts and their own success probability) it covers better than the percentile
interval where our rates often live, near 0 or 1 (a 3 % pooled rate, 95 % nominal: 0.76
against 0.66 over 10 episodes, 0.84 against 0.80 over 30), and as well elsewhere. Any bootstrap
interval runs narrow with few episodes: measured coverage is about 0.87 over 10 episodes and
0.91–0.94 over 30 for rates away from the bounds, so the paper-sized table's intervals
understate the uncertainty; the powered protocol's (100 episodes and more) are near nominal.

An interval is ``None`` where the bootstrap has nothing to measure: fewer than two episodes
that count (an episode without engaged steps adds nothing to a per-step rate), every episode
alike (the resamples all agree; a zero-width interval would claim a certainty ten equal
episodes do not give), or a ratio undefined on some resample.
"""

from __future__ import annotations

import warnings
import zlib
from dataclasses import dataclass

import numpy as np

from era.errors import InputError
from era.seeding import derive_seed

#: Confidence level of every interval in a result row; the columns are named for it
#: (``success_rate_ci95``), so it is a constant, not a setting.
CONFIDENCE = 0.95

#: Bootstrap resamples by default (``BenchConfig.bootstrap_resamples``).
RESAMPLES = 2000

#: The claims a paired comparison judges: "A > B" and "A < B".
CLAIMS = (">", "<")

#: Verdicts of a paired comparison.
HOLDS, DOES_NOT_HOLD, INCONCLUSIVE = "holds", "does not hold", "inconclusive"

Interval = tuple[float, float]
Terms = tuple[np.ndarray, np.ndarray]
"""Per-episode numerators and denominators of a pooled rate, ``(num, den)``, each of shape [n]."""


def bootstrap_seed(seed: int, *names: str) -> int:
    """The seed of one bootstrap, from the bench seed and names (method, block, metric, ...).

    Each name enters through the CRC-32 of all of it: :func:`era.seeding.derive_seed` reads only
    a string's first four bytes, which would give ``era@ep0`` and ``era@ep100`` the same seed.
    """
    return derive_seed(seed, "bootstrap", *(zlib.crc32(n.encode()) for n in names))


def _as_terms(num: np.ndarray, den: np.ndarray) -> Terms:
    num, den = np.asarray(num, dtype=np.float64), np.asarray(den, dtype=np.float64)
    if num.ndim != 1 or num.shape != den.shape:
        raise InputError(f"rate terms: expected two arrays of shape [n], got {num.shape} and {den.shape}")
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den)) and np.all(den >= 0)):
        raise InputError("rate terms: expected finite numerators and denominators >= 0")
    return num, den


def pooled(num: np.ndarray, den: np.ndarray) -> float | None:
    """``Σ num / Σ den``, or None when nothing is pooled (``Σ den = 0``)."""
    d = float(np.sum(den))
    return float(np.sum(num)) / d if d > 0 else None


def _ratio(num: np.ndarray, den: np.ndarray, axis: int = -1) -> np.ndarray:
    return num.sum(axis=axis) / den.sum(axis=axis)


def _ratio_difference(num_a: np.ndarray, den_a: np.ndarray, num_b: np.ndarray, den_b: np.ndarray,
                      axis: int = -1) -> np.ndarray:
    return num_a.sum(axis=axis) / den_a.sum(axis=axis) - num_b.sum(axis=axis) / den_b.sum(axis=axis)


def _bca(data: tuple[np.ndarray, ...], statistic, seed: int, resamples: int, confidence: float,
         point_if_constant: bool = False) -> Interval | None:
    """The BCa interval of ``statistic`` over paired resamples of ``data``'s episodes. Where every
    resample gives the same value the interval is that point (``point_if_constant``: a paired
    difference that no resample changes, e.g. A reaches every goal and B none) or None."""
    from scipy.stats import bootstrap

    with warnings.catch_warnings(), np.errstate(divide="ignore", invalid="ignore"):
        warnings.simplefilter("ignore")  # degenerate and undefined cases are read off the result below
        res = bootstrap(data, statistic, n_resamples=resamples, paired=True, vectorized=True, method="BCa",
                        confidence_level=confidence, rng=np.random.default_rng(seed))
    dist = np.asarray(res.bootstrap_distribution)
    if not np.all(np.isfinite(dist)):
        return None
    if np.ptp(dist) <= 1e-12 * max(1.0, float(np.abs(dist).max())):
        return (float(dist.flat[0]), float(dist.flat[0])) if point_if_constant else None
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None
    return lo, hi


def _check(resamples: int, confidence: float) -> None:
    if not (isinstance(resamples, int) and not isinstance(resamples, bool) and resamples >= 0):
        raise InputError(f"resamples: expected an integer >= 0, got {resamples!r}")
    if not (isinstance(confidence, float) and 0.0 < confidence < 1.0):
        raise InputError(f"confidence: expected a number in (0, 1), got {confidence!r}")


def rate_interval(num: np.ndarray, den: np.ndarray, *, seed: int, resamples: int = RESAMPLES,
                  confidence: float = CONFIDENCE) -> Interval | None:
    """Bootstrap interval of the pooled rate ``Σ num / Σ den`` over episodes.

    Args:
        num, den: per-episode numerators and denominators, shape [n] (e.g. safe and engaged steps).
        seed: the bootstrap's seed (:func:`bootstrap_seed`); the same seed gives the same interval.
        resamples: bootstrap resamples (0: no interval).
        confidence: confidence level.

    Returns:
        ``(lo, hi)``, or None (fewer than two episodes with ``den > 0``, every episode's ratio the
        same, or ``resamples == 0``).

    Episodes with ``den = 0`` add nothing to either sum, so they are left out of the resampling:
    a resample then never pools nothing, and the interval is that of the rate per counted episode.
    """
    _check(resamples, confidence)
    num, den = _as_terms(num, den)
    keep = den > 0
    num, den = num[keep], den[keep]
    if resamples == 0 or len(den) < 2 or np.all(num / den == num[0] / den[0]):
        return None
    return _bca((num, den), _ratio, seed, resamples, confidence)


@dataclass(frozen=True)
class PairedComparison:
    """A paired comparison of one rate between methods A and B on the same episodes."""

    claim: str
    """``">"`` (A's rate is higher) or ``"<"``."""
    a: float | None
    """A's pooled rate (None: nothing pooled)."""
    b: float | None
    difference: float | None
    """``a − b``."""
    ci95: Interval | None
    """Bootstrap interval of the difference (episode indices resampled jointly for A and B)."""
    verdict: str
    """``holds`` (the interval lies entirely on the claimed side of 0), ``does not hold`` (entirely
    on the other side) or ``inconclusive`` (it contains 0, or there is no interval)."""
    episodes: int
    """Paired episodes."""

    def describe(self, a: str = "A", b: str = "B", metric: str = "rate") -> str:
        """One line, e.g. ``era > vpf on success_rate: 0.812 vs 0.743, +0.069 [+0.012, +0.120] (10 episodes): holds``."""
        def f(x: float | None) -> str:
            return "–" if x is None else f"{x:.4g}"

        d = "–" if self.difference is None else f"{self.difference:+.4g}"
        ci = "[–]" if self.ci95 is None else f"[{self.ci95[0]:+.4g}, {self.ci95[1]:+.4g}]"
        return (f"{a} {self.claim} {b} on {metric}: {f(self.a)} vs {f(self.b)}, {d} {ci} "
                f"({self.episodes} episodes): {self.verdict}")


def verdict(interval: Interval | None, claim: str = ">") -> str:
    """The three-valued verdict on "A > B" (or "A < B") from the interval of ``A − B``."""
    if claim not in CLAIMS:
        raise InputError(f"claim: expected one of {', '.join(CLAIMS)}, got {claim!r}")
    if interval is None:
        return INCONCLUSIVE
    lo, hi = interval
    above, below = lo > 0, hi < 0
    if claim == "<":
        above, below = below, above
    return HOLDS if above else DOES_NOT_HOLD if below else INCONCLUSIVE


def paired_comparison(a: Terms, b: Terms, claim: str = ">", *, seed: int, resamples: int = RESAMPLES,
                      confidence: float = CONFIDENCE) -> PairedComparison:
    """Bootstrap the difference of a pooled rate between two methods on the same episodes.

    Args:
        a, b: each method's per-episode ``(num, den)``, episode ``i`` of ``a`` the same seeded
            episode as episode ``i`` of ``b`` (same block, same index).
        claim: ``">"`` to judge "A > B", ``"<"`` for "A < B".
        seed: the bootstrap's seed (:func:`bootstrap_seed`).
        resamples: bootstrap resamples (0: no interval, verdict inconclusive).
        confidence: confidence level of the interval the verdict reads.

    Each resample draws one set of episode indices for both methods, recomputes each method's
    pooled rate on it and takes the difference; the interval is the BCa interval of that
    difference. Episodes where neither method has ``den > 0`` add nothing and are left out.

    Example:
        >>> safe_a, eng_a = np.array([40, 35, 50]), np.array([50, 40, 55])
        >>> safe_b, eng_b = np.array([20, 15, 30]), np.array([50, 45, 52])
        >>> paired_comparison((safe_a, eng_a), (safe_b, eng_b), ">", seed=0).verdict
        'holds'
    """
    _check(resamples, confidence)
    verdict(None, claim)  # validates the claim
    (na, da), (nb, db) = _as_terms(*a), _as_terms(*b)
    if na.shape != nb.shape:
        raise InputError(f"paired comparison: {len(na)} episodes for A but {len(nb)} for B (pair the same episodes)")
    va, vb = pooled(na, da), pooled(nb, db)
    diff = None if va is None or vb is None else va - vb
    keep = (da > 0) | (db > 0)
    interval = None
    if diff is not None and resamples > 0 and keep.sum() >= 2:
        interval = _bca((na[keep], da[keep], nb[keep], db[keep]), _ratio_difference, seed, resamples, confidence,
                        point_if_constant=True)
    return PairedComparison(claim, va, vb, diff, interval, verdict(interval, claim), len(na))
