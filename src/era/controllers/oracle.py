"""The privileged ``oracle`` planner: the ceiling of every benchmark table.

**It cheats by design and is never a deployable controller.** Before each decision the episode
runner hands it the world's true state (:class:`era.world.state.Truth`: every intruder's position,
base velocity and oscillation state, the ego's exact state, the world's limits), which no
on-board sensor gives. It exists to say how good a controller could be in a block, and as a
teacher a learner may imitate (with ``sensing_radius`` set to the event trigger's 5 m it plans
only against the intruders an event list would hold, though with their true motion models).

Each decision is a sampling-based receding-horizon search, vectorised over environments ×
candidates × predicted steps × intruders (no loop over any of them):

1. **Candidates**: velocity commands along rings of directions in the goal's heading frame
   (``OracleConfig.elevations_deg`` × ``ring_sizes``, 82 by default) at each of ``speeds``
   (1.5, 3, 5 m/s), plus the nominal velocity (the VPF's attraction), the current velocity
   (hold) and a brake (zero): 249 commands by default.
2. **Prediction**: each command is held over the horizon; the ego tracks it exactly as the world
   steps it (``v ← v + clip(v_cmd − v, a_max·dt)``, ``p ← p + v·dt``, in closed form), and every
   intruder follows its true motion model (constant base velocity plus the bird's sinusoidal
   oscillation, in the world's phase; statics at rest; altitudes held in the band the world keeps
   them in). Intruders that cannot come within the warning distance of any reachable ego position
   are left out first; every physics step of the horizon is checked (the world's metric is per
   step), the distances in float32 relative to the ego.
3. **Score**: per predicted step (weighted ``discount ** t``), the minimum surface distance over
   the intruders and the ground/ceiling planes costs ``collision_cost`` (+ depth) when negative,
   ``warning_cost`` (+ depth) when below the warning distance; then goal distance at the horizon's
   end, the distance to the nominal velocity and (optionally) to the previous command. The
   cheapest candidate is flown; ties go to the earliest (nominal first). No randomness.

Without a truth snapshot (a caller that is not :func:`era.world.rollout.run_episode`, e.g. the contract
test on bare observations) it falls back to the VPF on the observation, counted as ``no_truth``
in :meth:`stats` and flagged in the trace.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from era.config import replace
from era.controllers.base import Controller
from era.controllers.config import OracleConfig
from era.controllers.vpf import VPFController
from era.errors import InputError
from era.forecast.predict import Prediction, predict
from era.forecast.scene import Scene, scene_from_truth
from era.forecast.search import SEARCH_KINDS, direction_pattern, search, search_candidates
from era.world.config import VPFConfig, WorldConfig
from era.world.events import Observation


class OracleController(Controller):
    """Privileged sampling planner on the world's true state; a ceiling, not a controller to deploy.

    Args:
        config: the search it flies (horizon, candidates, cost weights) and its sensing radius.
        sensing_radius: overrides ``config.sensing_radius`` (m); None keeps the config's.
        v_max: commands never exceed this (m/s), nor the world's own limit.
    """

    name = "oracle"
    privileged = True

    def __init__(self, config: OracleConfig | None = None, sensing_radius: float | None = None,
                 v_max: float = WorldConfig().v_max):
        cfg = config or OracleConfig()
        if sensing_radius is not None:
            cfg = replace(cfg, sensing_radius=float(sensing_radius))
        self.config = cfg
        self.v_max = float(v_max)
        self._pattern = direction_pattern(cfg)  # [Nd,3] local
        self._fallback = VPFController(VPFConfig(nominal=cfg.nominal, v_max=self.v_max))
        self._truth: Any = None
        self._prev: np.ndarray | None = None
        self._counts = {"plans": 0, "no_truth": 0, "infeasible": 0, "scored": 0}

    # -- contract ----------------------------------------------------------------------------

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        super().reset(seed, batch_size)
        self._truth = None
        self._prev = None
        self._counts = {"plans": 0, "no_truth": 0, "infeasible": 0, "scored": 0}

    def see(self, truth: Any) -> None:
        """Take the true state for the next decision (used once, then dropped)."""
        self._truth = truth

    def stats(self) -> dict[str, int]:
        """Planned decisions, VPF fallbacks for want of a truth snapshot, decisions where every
        candidate predicted a collision (``infeasible``) and candidates scored, since reset."""
        return dict(self._counts)

    def _act(self, obs: Observation) -> np.ndarray:
        return self._decide(obs)[0]

    def _act_with_trace(self, obs: Observation) -> tuple[np.ndarray, list[dict[str, Any]]]:
        cmd, info = self._decide(obs)
        if info is None:
            _, vpf_traces = self._fallback.act_with_trace(obs)
            return cmd, [{**t, "controller": self.name, "vpf_without_truth": True} for t in vpf_traces]
        traces = []
        for b in range(obs.batch_size):
            k = int(info["index"][b])
            traces.append({
                "controller": self.name,
                "vpf_without_truth": False,
                "candidate": k,
                "candidate_kind": SEARCH_KINDS[k] if k < len(SEARCH_KINDS) else "sampled",
                "candidates": int(info["n_candidates"]),
                "intruders_considered": int(info["considered"][b]),
                "collision_free_candidates": int(info["free"][b]),
                "predicted_min_clearance": float(info["min_clearance"][b]),
                "cost": float(info["cost"][b]),
                "command": cmd[b].tolist(),
            })
        return cmd, traces

    # -- planning ----------------------------------------------------------------------------

    def _decide(self, obs: Observation) -> tuple[np.ndarray, dict[str, Any] | None]:
        truth, self._truth = self._truth, None
        if truth is None:
            self._counts["no_truth"] += obs.batch_size
            return self._fallback.act(obs), None
        if truth.ego_pos.shape[0] != obs.batch_size:
            raise InputError(f"truth: snapshot of {truth.ego_pos.shape[0]} environments for an observation of "
                             f"{obs.batch_size}")
        cmd, info = self.plan(truth)
        self._counts["plans"] += obs.batch_size
        self._counts["scored"] += obs.batch_size * int(info["n_candidates"])
        self._counts["infeasible"] += int((info["free"] == 0).sum())
        return cmd, info

    def scene(self, truth: Any) -> Scene:
        """The forecast's scene of a truth snapshot: the true motion, inside the planner's sensing radius."""
        return scene_from_truth(truth, self.config.sensing_radius)

    def candidates(self, truth: Any) -> np.ndarray:
        """The candidate commands [B,C,3] (m/s): nominal, hold, brake, then the sampled rings."""
        scene = self.scene(truth)
        return search_candidates(scene.goal_delta, scene.ego_vel, self.config, self._pattern,
                                 min(self.v_max, float(truth.v_max)))

    def predict(self, truth: Any, cmds: np.ndarray) -> Prediction:
        """Predict every command [B,C,3] held over the horizon against the true motion of every body
        (:func:`era.forecast.predict.predict`)."""
        return predict(self.scene(truth), cmds, self.config, self.v_max)

    def plan(self, truth: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """Score every candidate against the predicted motion of every body; the best commands [B,3]."""
        cmd, info = search(self.scene(truth), self.config, self._pattern, self.v_max, self._prev)
        self._prev = cmd.copy()
        return cmd, info
