"""The world behind Gymnasium's contract, registered as ``era/UAVAvoid-v0``.

Actions are velocity commands (m/s, clipped to ``v_max``). Observations are either the
padded event list (``observation="events"``: a Dict of events, mask and ego terms, padded to
the world's intruder slots) or the fixed-width nearest-N vector RL baselines use
(``observation="nearest"``). The reward is DESIGN §5's.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..actions import nominal_velocity
from ..config import (
    EVENT_DIM,
    SAFE,
    EventConfig,
    NominalConfig,
    RewardConfig,
    WorldConfig,
)
from ..errors import ConfigError
from ..events import Observation, fixed_width, fixed_width_size, observe
from ..rewards import step_reward
from .sim import World
from .spawners import make_spawner

ENV_ID = "era/UAVAvoid-v0"


class UAVAvoidEnv(gym.Env):
    """One UAV flying to a goal through intruders.

    Args:
        spawner: ``expert``, ``none``, or a curriculum profile (``easy`` … ``extreme``).
        difficulty: curriculum difficulty in [0, 1] (default: the profile's).
        observation: ``events`` (Dict) or ``nearest`` (flat Box).
        nearest: events kept by the ``nearest`` observation.
        goal_range: the ``nearest`` observation shortens goal offsets to this length (m).
        action: ``velocity`` (the command, m/s) or ``residual`` (in [-1, 1]³, times v_max, added to
            the nominal velocity; ignored, like ERA's, when nothing is in range).
        max_steps: truncation limit.
    """

    metadata = {"render_modes": []}

    def __init__(self, spawner: str = "medium", difficulty: float | None = None, observation: str = "events",
                 nearest: int = 8, max_steps: int = 2000, goal_range: float | None = None, action: str = "velocity",
                 world_config: WorldConfig | None = None,
                 event_config: EventConfig | None = None, reward_config: RewardConfig | None = None):
        if observation not in ("events", "nearest"):
            raise ConfigError("observation", observation, "'events' or 'nearest'")
        if action not in ("velocity", "residual"):
            raise ConfigError("action", action, "'velocity' or 'residual'")
        if not (isinstance(nearest, int) and nearest >= 1):
            raise ConfigError("nearest", nearest, "an integer >= 1")
        if not (isinstance(max_steps, int) and max_steps >= 1):
            raise ConfigError("max_steps", max_steps, "an integer >= 1")
        self.world_config = world_config or WorldConfig()
        self.event_config = event_config or EventConfig()
        self.reward_config = reward_config or RewardConfig()
        self.world = World(self.world_config, 1, make_spawner(spawner, difficulty))
        self.observation_mode, self.nearest, self.max_steps = observation, nearest, max_steps
        self.goal_range, self.action_mode = goal_range, action
        self.nominal = NominalConfig()
        v = self.world_config.v_max
        lim = 1.0 if action == "residual" else v
        self.action_space = spaces.Box(-lim, lim, shape=(3,), dtype=np.float32)
        self._next_spawner: Any = None
        M = self.world_config.max_intruders
        inf = np.float32(np.inf)
        if observation == "events":
            self.observation_space = spaces.Dict({
                "events": spaces.Box(-inf, inf, shape=(M, EVENT_DIM), dtype=np.float32),
                "mask": spaces.Box(0.0, 1.0, shape=(M,), dtype=np.float32),
                "ego_velocity": spaces.Box(-inf, inf, shape=(3,), dtype=np.float32),
                "goal_delta": spaces.Box(-inf, inf, shape=(3,), dtype=np.float32),
            })
        else:
            self.observation_space = spaces.Box(-inf, inf, shape=(fixed_width_size(nearest),), dtype=np.float32)
        self.observation: Observation | None = None
        self._goal_distance = 0.0

    def _encode(self, obs: Observation) -> Any:
        if self.observation_mode == "nearest":
            return fixed_width(obs, self.nearest, self.goal_range)[0]
        M = self.world_config.max_intruders
        k = obs.mask.shape[1]
        events = np.zeros((M, EVENT_DIM), dtype=np.float32)
        mask = np.zeros(M, dtype=np.float32)
        events[:k] = obs.events[0]
        mask[:k] = obs.mask[0]
        return {"events": events, "mask": mask, "ego_velocity": obs.ego_velocity[0].astype(np.float32),
                "goal_delta": obs.goal_delta[0].astype(np.float32)}

    def set_curriculum(self, profile: str, difficulty: float) -> None:
        """Use this curriculum profile and difficulty from the next reset on (training schedules)."""
        self._next_spawner = make_spawner(profile, difficulty)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self._next_spawner is not None:
            self.world.spawner, self._next_spawner = self._next_spawner, None
        state = self.world.reset(self.np_random)
        self.observation = observe(state, self.event_config)
        self._goal_distance = float(np.linalg.norm(state.goal[0] - state.ego_pos[0]))
        return self._encode(self.observation), {"goal_distance": self._goal_distance}

    def step(self, action):
        if self.observation is None:
            raise RuntimeError("call reset() before step()")
        engaged_before = bool(self.observation.mask.any())
        a = np.asarray(action, dtype=np.float64).reshape(1, 3)
        if self.action_mode == "residual":
            residual = np.clip(a, -1.0, 1.0) * self.world_config.v_max * engaged_before
            a = nominal_velocity(self.observation.goal_delta, self.nominal) + residual
        out = self.world.step(a)
        progress = self._goal_distance - out.goal_distance[0]
        self._goal_distance = float(out.goal_distance[0])
        engaged = engaged_before or out.outcome[0] != SAFE
        reward = step_reward(out.outcome, out.min_surface_distance, np.array([progress]), np.array([engaged]),
                             out.newly_reached, self.reward_config)
        self.observation = observe(self.world.state, self.event_config)
        terminated = bool(out.reached[0])
        truncated = bool(self.world.state.steps[0] >= self.max_steps) and not terminated
        info = {"outcome": int(out.outcome[0]), "min_surface_distance": float(out.min_surface_distance[0]),
                "goal_distance": self._goal_distance, "engaged": engaged}
        return self._encode(self.observation), float(reward[0]), terminated, truncated, info
