import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from era.errors import ConfigError
from era.world.env import ENV_ID
from era.world.events import fixed_width_size


@pytest.mark.parametrize("observation", ["events", "nearest"])
def test_env_passes_gymnasium_checker(observation):
    env = gym.make(ENV_ID, observation=observation, spawner="medium", max_steps=200)
    check_env(env.unwrapped, skip_render_check=True)


def test_nearest_observation_width_and_episode_flow():
    env = gym.make(ENV_ID, observation="nearest", nearest=6, spawner="extreme", max_steps=50)
    obs, info = env.reset(seed=3)
    assert obs.shape == (fixed_width_size(6),) and obs.dtype == np.float32
    total, done, steps = 0.0, False, 0
    while not done:
        obs, r, term, trunc, info = env.step(np.array([3.0, 1.0, 0.0], dtype=np.float32))
        total += r
        steps += 1
        done = term or trunc
    assert steps == 50 and trunc and np.isfinite(total)
    assert info["outcome"] in (0, 1, 2)


def test_same_seed_same_rollout():
    def roll(seed):
        env = gym.make(ENV_ID, spawner="medium", max_steps=40)
        obs, _ = env.reset(seed=seed)
        rewards = [env.step(np.array([3.0, 1.0, 0.5], dtype=np.float32))[1] for _ in range(40)]
        return obs["events"], rewards

    a, b = roll(11), roll(11)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]


def test_env_reaches_goal_with_big_bonus():
    env = gym.make(ENV_ID, spawner="none", max_steps=1000)
    env.reset(seed=0)
    unwrapped = env.unwrapped
    done, r = False, 0.0
    while not done:
        g = unwrapped.observation.goal_delta[0]
        _, r, term, trunc, _ = env.step((3.0 * g / np.linalg.norm(g)).astype(np.float32))
        done = term or trunc
    assert term and r > 50


def test_bad_env_options():
    with pytest.raises(ConfigError, match="observation"):
        gym.make(ENV_ID, observation="pixels")
