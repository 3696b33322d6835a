"""The world behind Gymnasium's contract, registered as ``era/UAVAvoid-v0``.

Actions are velocity commands (m/s, clipped to ``v_max``). Observations are either the
padded event list (``observation="events"``: a Dict of events, mask and ego terms, padded to
the world's intruder slots plus one row per plane, the ground and a ceiling) or the fixed-width
nearest-N vector RL baselines use (``observation="nearest"``). The reward is :mod:`era.world.rewards`' shaping; its
"nothing in range" bonus and the ``engaged`` flag look at intruders (the ground is in view
whenever the ego is below the sensing radius; getting close to it is a warning step anyway).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from era.codes import EVENT_DIM, is_engaged
from era.errors import ConfigError
from era.world.actions import nominal_velocity
from era.world.config import EventConfig, NominalConfig, RewardConfig, WorldConfig
from era.world.events import Observation, fixed_width, fixed_width_size, observe
from era.world.render import Renderer
from era.world.rewards import step_reward
from era.world.sim import World
from era.world.spawners.registry import make_spawner

ENV_ID = "era/UAVAvoid-v0"


class UAVAvoidEnv(gym.Env):
    """One UAV flying to a goal through intruders.

    Args:
        spawner: a name in ``era.world.spawners.registry.SPAWNERS``: ``expert``, ``none``, a curriculum profile
            (``easy`` … ``extreme``), a fork block.
        difficulty: curriculum difficulty in [0, 1] (default: the profile's).
        observation: ``events`` (Dict) or ``nearest`` (flat Box).
        nearest: events kept by the ``nearest`` observation.
        goal_range: the ``nearest`` observation shortens goal offsets to this length (m).
        action: ``velocity`` (the command, m/s) or ``residual`` (in [-1, 1]³, times v_max, added to
            the nominal velocity; ignored, like ERA's, when nothing is in range).
        max_steps: truncation limit.
        render_mode: ``rgb_array`` (``render()`` returns an H×W×3 uint8 image: the world from
            above and from the side) or ``human`` (a matplotlib window, redrawn every step).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, spawner: str = "medium", difficulty: float | None = None, observation: str = "events",
                 nearest: int = 8, max_steps: int = 2000, goal_range: float | None = None, action: str = "velocity",
                 world_config: WorldConfig | None = None,
                 event_config: EventConfig | None = None, reward_config: RewardConfig | None = None,
                 render_mode: str | None = None):
        if observation not in ("events", "nearest"):
            raise ConfigError("observation", observation, "'events' or 'nearest'")
        if action not in ("velocity", "residual"):
            raise ConfigError("action", action, "'velocity' or 'residual'")
        if not (isinstance(nearest, int) and nearest >= 1):
            raise ConfigError("nearest", nearest, "an integer >= 1")
        if not (isinstance(max_steps, int) and max_steps >= 1):
            raise ConfigError("max_steps", max_steps, "an integer >= 1")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError("render_mode", render_mode, "None, 'human' or 'rgb_array'")
        self.render_mode = render_mode
        self._renderer: Any = None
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
        # event rows: every intruder slot, plus the ground and a ceiling
        M = self.world_config.max_intruders + int(self.world_config.ground) + int(self.world_config.ceiling is not None)
        self._rows = M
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
        M = self._rows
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
        if self.render_mode is not None:
            self._draw_hook("reset")
        return self._encode(self.observation), {"goal_distance": self._goal_distance}

    def step(self, action):
        if self.observation is None:
            raise RuntimeError("call reset() before step()")
        in_range = bool(self.observation.mask.any())  # anything, the ground included, in range
        engaged_before = bool(self.observation.intruder_mask.any())  # an intruder in range
        a = np.asarray(action, dtype=np.float64).reshape(1, 3)
        if self.action_mode == "residual":
            residual = np.clip(a, -1.0, 1.0) * self.world_config.v_max * in_range
            a = nominal_velocity(self.observation.goal_delta, self.nominal) + residual
        out = self.world.step(a)
        progress = self._goal_distance - out.goal_distance[0]
        self._goal_distance = float(out.goal_distance[0])
        engaged = bool(is_engaged(engaged_before, out.outcome[0]))
        reward = step_reward(out.outcome, out.min_surface_distance, np.array([progress]), np.array([engaged]),
                             out.newly_reached, self.reward_config)
        self.observation = observe(self.world.state, self.event_config)
        terminated = bool(out.reached[0])
        truncated = bool(self.world.state.steps[0] >= self.max_steps) and not terminated
        info = {"outcome": int(out.outcome[0]), "min_surface_distance": float(out.min_surface_distance[0]),
                "goal_distance": self._goal_distance, "engaged": engaged}
        if self.render_mode is not None:
            self._draw_hook("step")
        return self._encode(self.observation), float(reward[0]), terminated, truncated, info

    # -- rendering (era.world.render) --------------------------------------------------------

    def _draw_hook(self, event: str) -> None:
        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, self.world_config, fps=self.metadata["render_fps"])
        (self._renderer.reset if event == "reset" else self._renderer.step)(self.world.state)
        if self.render_mode == "human":
            self._renderer.draw(self.world.state)

    def render(self):
        """The current frame: an H×W×3 uint8 array (``rgb_array``), or drawn in a window (``human``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode: pass render_mode='rgb_array' or 'human'")
            return None
        if self.observation is None:
            raise RuntimeError("call reset() before render()")
        return self._renderer.draw(self.world.state)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()
