"""Every benchmark metric, defined once (docs/definitions.md repeats these).

Per-step rates are taken over *engaged* steps (an intruder in the event list, or the step was
not safe: :func:`era.codes.is_engaged`, one definition that the world's reward uses too), pooled
across the episodes of a block, so ``success + warning + collision = 1``; refinement's and PPO's
training curves take theirs from :func:`step_rates` and :func:`engaged_rate`.
Conditional metrics use goal-reached episodes only. A metric with nothing to average over
is ``None``, never NaN.

Per-flight figures count episodes: the crash-free rate (no collision step), the deadlock rate
(the step limit hit, so the goal not reached, within ``BenchConfig.deadlock_radius`` of the goal)
and the median and 5th percentile of the episodes' minimum surface clearance. Every rate of
:data:`INTERVAL_RATES` carries ``<rate>_ci95``, its 95 % bootstrap interval over episodes
(:mod:`era.eval.stats`), ``[lo, hi]`` or None. Every pooled metric is ``Σ num / Σ den`` over
episodes, with the terms of :func:`rate_terms`: the row, its intervals and the paired
comparisons (:func:`compare_methods`) all read them there.
"""

from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any

import numpy as np

from era.codes import COLLISION, SAFE, WARNING
from era.errors import InputError, UnknownNameError
from era.eval.config import BenchConfig
from era.eval.stats import PairedComparison, Terms, bootstrap_seed, paired_comparison, pooled, rate_interval
from era.world.rollout import EpisodeRecord

#: Result-row columns, in the order of the paper's Table II, then the extras.
ROW_COLUMNS = (
    "method", "refinement_episodes", "block", "n_episodes",
    "success_rate", "success_rate_ci95", "collision_rate", "collision_rate_ci95", "warning_rate", "warning_rate_ci95",
    "goal_reach_rate", "goal_reach_rate_ci95", "avg_steps", "avg_final_distance", "reaction_time_ms", "bank_size",
    "engaged_steps", "crash_free_rate", "crash_free_rate_ci95", "deadlock_rate", "deadlock_rate_ci95",
    "collision_steps_per_flight", "collision_steps_per_flight_ci95", "warning_steps_per_flight",
    "min_clearance_median", "min_clearance_p5",
    "cond_success_rate", "cond_collision_rate", "cond_warning_rate", "cond_avg_steps",
    "cond_avg_final_distance", "cond_episodes",
    "goal_projection_efficiency", "excess_path_ratio", "mean_jerk", "mean_abs_curvature",
    "min_clearance", "filter_rejection_rate", "forced_nearest_rate", "coverage_fallback_rate", "mean_confidence",
    "solver_failure_rate", "failsafe_rate", "unsafe_proposal_rate", "override_rate", "search_rate",
    "candidates_scored_per_decision",
)

#: The metrics that carry a 95 % bootstrap interval (``<metric>_ci95``): per engaged step, then per flight.
INTERVAL_RATES = ("success_rate", "collision_rate", "warning_rate", "goal_reach_rate", "crash_free_rate",
                  "deadlock_rate", "collision_steps_per_flight")

#: Below this speed (m/s) curvature is not defined and the step is left out.
CURVATURE_MIN_SPEED = 0.1

#: The per-engaged-step rates and the outcome each counts (training curves read them here too).
STEP_RATES = {"success_rate": SAFE, "collision_rate": COLLISION, "warning_rate": WARNING}


def engaged_rate(count: Any, engaged_steps: Any) -> float | None:
    """A per-engaged-step rate ``count / engaged_steps``; None when no step was engaged."""
    return count / engaged_steps if engaged_steps else None


def step_rates(outcome: np.ndarray, engaged: np.ndarray) -> dict[str, float | None]:
    """The :data:`STEP_RATES` of one run of steps: [T] outcome codes, [T] engaged flags."""
    out = np.asarray(outcome)[np.asarray(engaged, dtype=bool)]
    return {name: engaged_rate(int((out == code).sum()), len(out)) for name, code in STEP_RATES.items()}


@dataclass(frozen=True)
class EpisodeMetrics:
    """The per-episode numbers a block row is built from."""

    seed: int
    steps: int
    reached: bool
    final_distance: float
    engaged_steps: int
    safe_steps: int
    warning_steps: int
    collision_steps: int
    min_clearance: float | None  # min surface distance over the episode (None: no intruder ever)
    reaction_time_ms: float  # mean decision wall time
    goal_projection_efficiency: float | None
    excess_path_ratio: float | None
    mean_jerk: float | None
    mean_abs_curvature: float | None
    controller_stats: dict[str, int] = field(default_factory=dict)
    """The controller's counters for the episode (ERA: retrievals, candidates, rejected, forced_nearest)."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "EpisodeMetrics":
        """An episode back from ``results.json``'s ``episodes`` list (its other keys are ignored)."""
        missing = [f.name for f in fields(cls) if f.name not in data
                   and f.default is MISSING and f.default_factory is MISSING]
        if missing:
            raise InputError(f"episode metrics: missing {', '.join(missing)}")
        return cls(**{f.name: data[f.name] for f in fields(cls) if f.name in data})


def trajectory_quality(positions: np.ndarray, velocities: np.ndarray, goal: np.ndarray,
                       dt: float) -> dict[str, float | None]:
    """The four trajectory-quality metrics of the paper's Fig. 8 for one path.

    * goal-projection efficiency: ``Σ Δp_t · unit(g − p_t) / Σ ‖Δp_t‖`` (1 = every metre toward the goal);
    * excess path ratio: ``path length / ‖g − p_0‖ − 1``;
    * mean jerk magnitude: mean ‖d³p/dt³‖ from the ego's actual velocity (m/s³);
    * mean absolute curvature: mean ``‖v × a‖ / ‖v‖³`` over steps faster than 0.1 m/s (1/m).
    """
    dp = np.diff(positions, axis=0)
    step_len = np.linalg.norm(dp, axis=1)
    path = float(step_len.sum())
    to_goal = goal[None, :] - positions[:-1]
    to_goal_n = np.linalg.norm(to_goal, axis=1)
    proj = np.einsum("tk,tk->t", dp, to_goal / np.maximum(to_goal_n, 1e-9)[:, None])
    straight = float(np.linalg.norm(goal - positions[0]))
    acc = np.diff(velocities, axis=0) / dt
    jerk = np.diff(acc, axis=0) / dt
    v_mid = velocities[1:]
    speed = np.linalg.norm(v_mid, axis=1)
    fast = speed > CURVATURE_MIN_SPEED
    curv = np.linalg.norm(np.cross(v_mid[fast], acc[fast]), axis=1) / speed[fast] ** 3
    return {
        "goal_projection_efficiency": float(proj.sum() / path) if path > 1e-9 else None,
        "excess_path_ratio": path / straight - 1.0 if straight > 1e-9 else None,
        "mean_jerk": float(np.linalg.norm(jerk, axis=1).mean()) if len(jerk) else None,
        "mean_abs_curvature": float(curv.mean()) if len(curv) else None,
    }


def episode_metrics(rec: EpisodeRecord, dt: float, controller_stats: dict[str, int] | None = None) -> EpisodeMetrics:
    """Summarise one episode record."""
    eng = rec.engaged
    out = rec.outcome[eng]
    finite = rec.min_surface[np.isfinite(rec.min_surface)]
    return EpisodeMetrics(
        seed=rec.seed, steps=rec.steps, reached=rec.reached, final_distance=rec.final_distance,
        engaged_steps=int(eng.sum()), safe_steps=int((out == SAFE).sum()),
        warning_steps=int((out == WARNING).sum()), collision_steps=int((out == COLLISION).sum()),
        min_clearance=float(finite.min()) if len(finite) else None,
        reaction_time_ms=float(rec.decision_s.mean() * 1e3) if rec.steps else 0.0,
        **trajectory_quality(rec.positions, rec.velocities, rec.goal, dt),
        controller_stats=dict(controller_stats or {}),
    )


def _mean(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def _rates(eps: list[EpisodeMetrics]) -> tuple[float | None, float | None, float | None, int]:
    n = sum(e.engaged_steps for e in eps)
    return (*(engaged_rate(sum(getattr(e, k) for e in eps), n) for k in ("safe_steps", "collision_steps", "warning_steps")),
            n)


def rate_terms(eps: list[EpisodeMetrics], deadlock_radius: float = BenchConfig.deadlock_radius) -> dict[str, Terms]:
    """Every pooled metric's per-episode terms ``(num, den)`` (each of shape [n]): the metric is ``Σ num / Σ den``.

    * per engaged step: ``success_rate`` (safe / engaged steps), ``collision_rate``, ``warning_rate``;
    * per flight (``den = 1``): ``goal_reach_rate``, ``crash_free_rate`` (no collision step),
      ``deadlock_rate`` (the goal not reached, so the step limit hit, and the episode ended within
      ``deadlock_radius`` m of the goal), ``collision_steps_per_flight`` and
      ``warning_steps_per_flight`` (exposure: a method that reaches the goal sooner spends fewer
      steps near intruders, which the per-engaged-step rates do not show), ``avg_steps``,
      ``avg_final_distance`` (m);
    * per step: ``reaction_time_ms`` (each episode's mean decision time weighted by its steps).
    """
    def col(value: Any) -> np.ndarray:
        return np.array([value(e) for e in eps], dtype=np.float64)

    engaged, steps, one = col(lambda e: e.engaged_steps), col(lambda e: e.steps), np.ones(len(eps))
    return {
        "success_rate": (col(lambda e: e.safe_steps), engaged),
        "collision_rate": (col(lambda e: e.collision_steps), engaged),
        "warning_rate": (col(lambda e: e.warning_steps), engaged),
        "goal_reach_rate": (col(lambda e: e.reached), one),
        "crash_free_rate": (col(lambda e: e.collision_steps == 0), one),
        "deadlock_rate": (col(lambda e: not e.reached and e.final_distance <= deadlock_radius), one),
        "collision_steps_per_flight": (col(lambda e: e.collision_steps), one),
        "warning_steps_per_flight": (col(lambda e: e.warning_steps), one),
        "avg_steps": (steps, one),
        "avg_final_distance": (col(lambda e: e.final_distance), one),
        "reaction_time_ms": (col(lambda e: e.reaction_time_ms) * steps, steps),
    }


def block_row(method: str, block: str, eps: list[EpisodeMetrics], bank_size: int | None = None,
              checkpoint_episodes: int | None = None, bench: BenchConfig | None = None) -> dict[str, Any]:
    """One result row (the §6 columns) for a method on a block of episodes.

    ``checkpoint_episodes`` goes under ``refinement_episodes`` (the checkpoint's refinement
    episode; None for a method without one); ``n_episodes`` is the number of episodes pooled.
    ``bench`` gives the bootstrap's seed and resamples and the deadlock radius (default: ``BenchConfig()``).
    """
    if not eps:
        raise ValueError("block_row needs at least one episode")
    cfg = bench or BenchConfig()
    terms = rate_terms(eps, cfg.deadlock_radius)
    v = {k: pooled(*t) for k, t in terms.items()}
    seed = bootstrap_seed(cfg.seed, method, block)
    ci = {}
    for k in INTERVAL_RATES:
        interval = rate_interval(*terms[k], seed=seed, resamples=cfg.bootstrap_resamples)
        ci[k] = None if interval is None else list(interval)
    reached = [e for e in eps if e.reached]
    c_success, c_collision, c_warning, _ = _rates(reached)
    clear = np.array([e.min_clearance for e in eps if e.min_clearance is not None], dtype=np.float64)
    return {
        "method": method,
        "refinement_episodes": checkpoint_episodes,
        "block": block,
        "n_episodes": len(eps),
        "success_rate": v["success_rate"],
        "success_rate_ci95": ci["success_rate"],
        "collision_rate": v["collision_rate"],
        "collision_rate_ci95": ci["collision_rate"],
        "warning_rate": v["warning_rate"],
        "warning_rate_ci95": ci["warning_rate"],
        "goal_reach_rate": v["goal_reach_rate"],
        "goal_reach_rate_ci95": ci["goal_reach_rate"],
        "avg_steps": v["avg_steps"],
        "avg_final_distance": v["avg_final_distance"],
        "reaction_time_ms": v["reaction_time_ms"],
        "bank_size": bank_size,
        "engaged_steps": int(terms["success_rate"][1].sum()),
        "crash_free_rate": v["crash_free_rate"],
        "crash_free_rate_ci95": ci["crash_free_rate"],
        "deadlock_rate": v["deadlock_rate"],
        "deadlock_rate_ci95": ci["deadlock_rate"],
        "collision_steps_per_flight": v["collision_steps_per_flight"],
        "collision_steps_per_flight_ci95": ci["collision_steps_per_flight"],
        "warning_steps_per_flight": v["warning_steps_per_flight"],
        "min_clearance_median": float(np.median(clear)) if len(clear) else None,
        "min_clearance_p5": float(np.percentile(clear, 5)) if len(clear) else None,
        "cond_success_rate": c_success,
        "cond_collision_rate": c_collision,
        "cond_warning_rate": c_warning,
        "cond_avg_steps": _mean([float(e.steps) for e in reached]),
        "cond_avg_final_distance": _mean([e.final_distance for e in reached]),
        "cond_episodes": len(reached),
        "goal_projection_efficiency": _mean([e.goal_projection_efficiency for e in reached]),
        "excess_path_ratio": _mean([e.excess_path_ratio for e in reached]),
        "mean_jerk": _mean([e.mean_jerk for e in reached]),
        "mean_abs_curvature": _mean([e.mean_abs_curvature for e in reached]),
        "min_clearance": [e.min_clearance for e in eps],
        "filter_rejection_rate": _ratio(eps, "rejected", "candidates"),
        "forced_nearest_rate": _ratio(eps, "forced_nearest", "retrievals"),
        # ERA's coverage fallback (era.retrieval.confidence): share of engaged decisions (an intruder in the list) it
        # flew, and their mean confidence; forced_nearest_rate is the stability filter's all-rejected case
        "coverage_fallback_rate": _ratio(eps, "engaged_coverage_fallbacks", "engaged_decisions"),
        "mean_confidence": _ratio(eps, "confidence_sum", "confidence_decisions"),
        "solver_failure_rate": _ratio(eps, "failures", "solves"),
        "failsafe_rate": _ratio(eps, "failsafe_steps", "failsafe_decisions"),
        # ERA's verified retrieval (era.retrieval.verify), per verified engaged decision: proposals predicted to make
        # contact, decisions where another candidate flew, wide searches, and the candidates the forecast scored
        "unsafe_proposal_rate": _ratio(eps, "unsafe_proposals", "verified_decisions"),
        "override_rate": _ratio(eps, "overrides", "verified_decisions"),
        "search_rate": _ratio(eps, "searches", "verified_decisions"),
        "candidates_scored_per_decision": _first(_ratio(eps, "candidates_scored", "verified_decisions"),
                                                 _ratio(eps, "scored", "plans")),
    }


def _first(*values: float | None) -> float | None:
    """The first value that is not None."""
    return next((v for v in values if v is not None), None)


def _ratio(eps: list[EpisodeMetrics], num: str, den: str) -> float | None:
    """Pooled ratio of two controller counters (None if the controller keeps no such counters: a
    counter it does not keep is not a zero)."""
    d = sum(e.controller_stats.get(den, 0) for e in eps)
    if not d or not any(num in e.controller_stats for e in eps):
        return None
    return sum(e.controller_stats.get(num, 0) for e in eps) / d


def episodes_of(episodes: list[dict[str, Any]], method: str, block: str) -> tuple[list[int], list[EpisodeMetrics]]:
    """One method's episodes of one block from ``results.json``'s ``episodes`` list, in index order:
    their indices and metrics."""
    picked = sorted((e for e in episodes if e["method"] == method and e["block"] == block), key=lambda e: e["index"])
    return [e["index"] for e in picked], [EpisodeMetrics.from_dict(e) for e in picked]


def compare_methods(episodes: list[dict[str, Any]], block: str, a: str, b: str, metric: str = "success_rate",
                    claim: str = ">", bench: BenchConfig | None = None) -> PairedComparison:
    """The paired comparison of ``metric`` between methods ``a`` and ``b`` on ``block``'s episodes.

    Args:
        episodes: ``results.json``'s ``episodes`` list (:func:`era.eval.report.read_results`).
        block: the block both methods ran (same seeds, same indices).
        a, b: row labels.
        metric: a pooled metric of :func:`rate_terms` (the rates, ``avg_steps``, ``reaction_time_ms``, ...).
        claim: ``">"`` judges "a's metric is higher than b's", ``"<"`` "lower".
        bench: the run's protocol (its seed, bootstrap resamples and deadlock radius; default ``BenchConfig()``).

    Returns:
        :class:`era.eval.stats.PairedComparison`: both values, the difference ``a − b``, its 95 %
        interval and the verdict (``holds`` / ``does not hold`` / ``inconclusive``).

    Example::

        eps = read_results("out/results.json")["episodes"]
        cmp = compare_methods(eps, "extreme", "era", "vpf", "success_rate", ">", bench)
        cmp.verdict        # "holds", "does not hold" or "inconclusive"
        cmp.describe("era", "vpf", "success_rate")
    """
    cfg = bench or BenchConfig()
    (ia, ea), (ib, eb) = episodes_of(episodes, a, block), episodes_of(episodes, b, block)
    if not ea or not eb:
        raise InputError(f"paired comparison: no {block} episodes of {a if not ea else b!r}")
    if ia != ib:
        raise InputError(f"paired comparison: {a!r} and {b!r} did not run the same {block} episodes")
    ta, tb = rate_terms(ea, cfg.deadlock_radius), rate_terms(eb, cfg.deadlock_radius)
    if metric not in ta:
        raise UnknownNameError("pooled metric", metric, list(ta))
    return paired_comparison(ta[metric], tb[metric], claim, seed=bootstrap_seed(cfg.seed, "paired", block, a, b, metric),
                             resamples=cfg.bootstrap_resamples)
