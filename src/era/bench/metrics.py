"""Every benchmark metric, defined once (DESIGN §6; the README's Definitions repeat these).

Per-step rates are taken over *engaged* steps (the event list was not empty, or the step was
not safe), pooled across the episodes of a block, so ``success + warning + collision = 1``.
Conditional metrics use goal-reached episodes only. A metric with nothing to average over
is ``None``, never NaN.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..config import COLLISION, SAFE, WARNING
from ..rollout import EpisodeRecord

#: Result-row columns, in the order of the paper's Table II, then the extras.
ROW_COLUMNS = (
    "method", "episodes", "difficulty", "success_rate", "collision_rate", "warning_rate",
    "goal_reach_rate", "avg_steps", "avg_final_distance", "reaction_time_ms", "bank_size",
    "n_episodes", "engaged_steps",
    "cond_success_rate", "cond_collision_rate", "cond_warning_rate", "cond_avg_steps",
    "cond_avg_final_distance", "cond_episodes",
    "goal_projection_efficiency", "excess_path_ratio", "mean_jerk", "mean_abs_curvature",
    "min_clearance", "filter_rejection_rate", "fallback_rate", "solver_failure_rate",
)

#: Below this speed (m/s) curvature is not defined and the step is left out.
CURVATURE_MIN_SPEED = 0.1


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
    """The controller's counters for the episode (ERA: retrievals, candidates, rejected, fallbacks)."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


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
    engaged = sum(e.engaged_steps for e in eps)
    if engaged == 0:
        return None, None, None, 0
    return (sum(e.safe_steps for e in eps) / engaged, sum(e.collision_steps for e in eps) / engaged,
            sum(e.warning_steps for e in eps) / engaged, engaged)


def block_row(method: str, difficulty: str, eps: list[EpisodeMetrics], bank_size: int | None = None,
              checkpoint_episodes: int | None = None) -> dict[str, Any]:
    """One result row (the §6 columns) for a method on a block of episodes."""
    if not eps:
        raise ValueError("block_row needs at least one episode")
    success, collision, warning, engaged = _rates(eps)
    reached = [e for e in eps if e.reached]
    c_success, c_collision, c_warning, _ = _rates(reached)
    steps = sum(e.steps for e in eps)
    return {
        "method": method,
        "episodes": checkpoint_episodes,
        "difficulty": difficulty,
        "success_rate": success,
        "collision_rate": collision,
        "warning_rate": warning,
        "goal_reach_rate": len(reached) / len(eps),
        "avg_steps": steps / len(eps),
        "avg_final_distance": float(np.mean([e.final_distance for e in eps])),
        "reaction_time_ms": sum(e.reaction_time_ms * e.steps for e in eps) / steps if steps else 0.0,
        "bank_size": bank_size,
        "n_episodes": len(eps),
        "engaged_steps": engaged,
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
        "fallback_rate": _ratio(eps, "fallbacks", "retrievals"),
        "solver_failure_rate": _ratio(eps, "failures", "solves"),
    }


def _ratio(eps: list[EpisodeMetrics], num: str, den: str) -> float | None:
    """Pooled ratio of two controller counters (None if the controller has no such counters)."""
    d = sum(e.controller_stats.get(den, 0) for e in eps)
    return sum(e.controller_stats.get(num, 0) for e in eps) / d if d else None
