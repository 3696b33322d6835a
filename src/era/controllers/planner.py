"""The ``planner``: the oracle's search on the event list's forecast alone, the deployable baseline.

It sees exactly what ERA sees: each listed body at its listed position, moving at its listed
velocity (``Δv + v_ego``; statics at rest), the ground and ceiling from their events, the radii from
the type code, and the ego's own velocity and goal (:func:`era.forecast.search.search_events`, the
compiled forecast of :func:`era.forecast.scene.scene_from_events`).
On that forecast it runs the privileged oracle's sampling search: the same candidates (nominal,
hold, brake and 246 sampled commands by default), horizon and cost
(:class:`~era.forecast.config.SearchConfig`). Nothing is privileged: where the forecast is wrong (a
bird's sway, a turning drone, a body beyond the sensing radius) the planner is wrong with it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from era.controllers.base import Controller
from era.errors import ConfigError
from era.forecast.config import SearchConfig, WorldModelConfig
from era.forecast.search import SEARCH_KINDS, direction_pattern, search_events
from era.forecast.world_model import WorldModel, believe
from era.world.config import EventConfig, WorldConfig
from era.world.events import Observation
from era.world.probe import warm_up_observation


class PlannerController(Controller):
    """The search on the event list's forecast (deployable).

    Args:
        config: the search's candidates, horizon and cost weights (an oracle's settings: its
            ``OracleConfig.search``).
        world: the radii, ``a_max``, ``dt``, warning distance and planes the forecast uses.
        events: the sensing radius (the ego's altitude when no ground event is listed).
        world_model: plan on a world model's belief (:mod:`era.forecast.world_model`: each body tracked,
            filtered, kept through missed detections, moved by its own motion model, its uncertainty
            subtracted from the clearance) instead of the raw list.
        name: the method name rows carry (``planner``).
    """

    name = "planner"

    def __init__(self, config: SearchConfig | None = None, world: WorldConfig | None = None,
                 events: EventConfig | None = None, world_model: WorldModelConfig | None = None,
                 name: str | None = None):
        self.config = config or SearchConfig()
        if type(self.config) is not SearchConfig:  # an OracleConfig's sensing radius would mean nothing here
            raise ConfigError("config", self.config, "a SearchConfig (an OracleConfig's is its .search)")
        self.world = world or WorldConfig()
        self.events = events or EventConfig()
        self.world_model = None if world_model is None else WorldModel(world_model, self.world.dt)
        self.name = name or "planner"
        self.last_belief = None  # the world model's belief of the last decision
        self.v_max = float(self.world.v_max)
        self._pattern = direction_pattern(self.config)
        self._prev: np.ndarray | None = None
        self._counts = {"plans": 0, "infeasible": 0, "scored": 0}
        # compile (or load) the forecast's kernel now: the first decision in flight must not pay for it
        search_events(warm_up_observation(), np.zeros(1, np.int64), self.config, self._pattern, self.v_max, self.world,
                      self.events)

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        super().reset(seed, batch_size)
        if self.world_model is not None:
            self.world_model.reset(batch_size)
        self._prev = None
        self._counts = dict.fromkeys(self._counts, 0)

    def _decide(self, obs: Observation) -> tuple[np.ndarray, dict[str, Any]]:
        self.last_belief, obs, motion = believe(self.world_model, obs)
        cmd, info = search_events(obs, np.arange(obs.batch_size), self.config, self._pattern, self.v_max, self.world,
                                  self.events, self._prev, motion)
        self._prev = cmd.copy()
        c = self._counts
        c["plans"] += obs.batch_size
        c["infeasible"] += int((info["free"] == 0).sum())
        c["scored"] += obs.batch_size * int(info["n_candidates"])
        return cmd, info

    def _act(self, obs: Observation) -> np.ndarray:
        return self._decide(obs)[0]

    def _act_with_trace(self, obs: Observation) -> tuple[np.ndarray, list[dict[str, Any]]]:
        cmd, info = self._decide(obs)
        traces = []
        for b in range(len(cmd)):
            k = int(info["index"][b])
            traces.append({
                "controller": self.name, "candidate": k,
                "candidate_kind": SEARCH_KINDS[k] if k < len(SEARCH_KINDS) else "sampled",
                "candidates": int(info["n_candidates"]), "bodies_considered": int(info["considered"][b]),
                "collision_free_candidates": int(info["free"][b]),
                "predicted_min_clearance": float(info["min_clearance"][b]), "cost": float(info["cost"][b]),
                "command": cmd[b].tolist(),
            })
            if self.world_model is not None:
                traces[-1]["world_model"] = self.last_belief.describe(b, self.world.dt)
        return cmd, traces

    def stats(self) -> dict[str, int]:
        """Decisions planned, those where every candidate predicted a contact (``infeasible``), and the
        candidates scored, since reset."""
        return dict(self._counts)
