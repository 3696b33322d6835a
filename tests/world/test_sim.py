import math

import numpy as np
import pytest

from era.codes import COLLISION, SAFE, WARNING
from era.errors import ConfigError, InputError
from era.world.config import WorldConfig
from era.world.sim import World
from era.world.spawners.curriculum import CurriculumSpawner
from era.world.spawners.expert import ExpertSpawner
from era.world.state import classify, surface_distances
from utils import empty_world, fixed


def brute_force_surface(ego, r_ego, pos, radius, active):
    B, M = active.shape
    out = np.full((B, M), math.inf)
    for b in range(B):
        for m in range(M):
            if active[b, m]:
                d = math.sqrt(sum((pos[b, m, k] - ego[b, k]) ** 2 for k in range(3)))
                out[b, m] = d - r_ego - radius[b, m]
    return out


def test_surface_distances_match_brute_force():
    rng = np.random.default_rng(1)
    ego = rng.normal(size=(4, 3))
    pos = ego[:, None, :] + rng.normal(scale=0.6, size=(4, 7, 3))
    radius = rng.choice([0.15, 0.3], size=(4, 7))
    active = rng.random((4, 7)) < 0.7
    np.testing.assert_allclose(surface_distances(ego, 0.25, pos, radius, active),
                               brute_force_surface(ego, 0.25, pos, radius, active))


def test_outcome_classification_matches_definition():
    d = np.array([-0.3, -1e-9, 0.0, 0.5, 0.999, 1.0, 4.0, np.inf])
    expected = [COLLISION if x < 0 else WARNING if x < 1.0 else SAFE for x in d]
    assert classify(d, 1.0).tolist() == expected


def test_step_classifies_each_environment():
    world = empty_world(3)
    world.reset(np.random.default_rng(0), start=[0, 0, 5], goal=[100, 0, 5])  # 4.75 m clear of the ground
    # env 0: overlapping, env 1: 0.5 m apart (surfaces), env 2: far
    gaps = [0.4, 0.25 + 0.3 + 0.5, 10.0]
    world.spawn(np.arange(3), np.zeros(3, int), np.array([[g, 0, 5] for g in gaps]), np.zeros((3, 3)),
                np.zeros(3, np.int8))
    out = world.step(np.zeros((3, 3)))
    assert out.outcome.tolist() == [COLLISION, WARNING, SAFE]
    np.testing.assert_allclose(out.intruder_surface_distance, np.array(gaps) - 0.55)
    np.testing.assert_allclose(out.plane_distance, 5 - 0.25)
    np.testing.assert_allclose(out.min_surface_distance, np.minimum(np.array(gaps) - 0.55, 5 - 0.25))  # the ground too


def test_ego_tracks_command_within_acceleration_limit():
    cfg = WorldConfig()
    world = empty_world(2)
    world.reset(np.random.default_rng(0))
    prev = world.state.ego_vel.copy()
    for _ in range(30):
        world.step(np.array([[5.0, 0, 0], [0, -20.0, 0]]))  # the second is clipped to v_max
        dv = np.linalg.norm(world.state.ego_vel - prev, axis=1)
        assert np.all(dv <= cfg.a_max * cfg.dt + 1e-12)
        prev = world.state.ego_vel.copy()
    np.testing.assert_allclose(world.state.ego_vel, [[5, 0, 0], [0, -5, 0]])


def test_static_drone_and_bird_motion_models():
    world = empty_world(1)
    world.reset(np.random.default_rng(0), start=[0, 0, 5])
    world.spawn(np.zeros(3, int), np.arange(3), np.array([[10, 0, 5], [20, 0, 5], [30, 0, 5]]),
                np.array([[1, 0, 0], [0, 1, 0], [0, 0, 0]]), np.array([0, 1, 2], np.int8),
                amp=np.array([0, 0.5, 0]), freq=np.array([0, 1.0, 0]), lat=np.array([[0, 0, 1.0]] * 3))
    for _ in range(10):  # 0.5 s
        world.step(np.zeros((1, 3)))
    p = world.state.intr_pos[0]
    np.testing.assert_allclose(p[0], [10.5, 0, 5])  # drone: constant velocity
    np.testing.assert_allclose(p[1], [20, 0.5, 5 + 0.5 * math.sin(2 * math.pi * 0.5)], atol=1e-9)  # bird
    np.testing.assert_allclose(p[2], [30, 0, 5])  # static
    np.testing.assert_allclose(world.state.intr_radius[0, :3], [0.30, 0.15, 0.30])


def test_goal_reached_within_radius():
    world = empty_world(1)
    world.reset(np.random.default_rng(0), start=[0, 0, 0], goal=[2.2, 0, 0])
    out = world.step(np.array([[5.0, 0, 0]]))  # moves 0.025 m: 2.175 m away
    assert not out.reached[0]
    while not out.reached[0]:
        out = world.step(np.array([[5.0, 0, 0]]))
    assert out.newly_reached[0] and out.goal_distance[0] < 2.0


def test_same_seed_same_episode_different_seed_different():
    def run(seed):
        world = World(WorldConfig(), 2, CurriculumSpawner())
        world.reset(np.random.default_rng(seed))
        for _ in range(60):
            world.step(np.tile([3.0, 1.0, 0.0], (2, 1)))
        return world.state.intr_pos.copy()

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


@pytest.mark.parametrize("field, value", [
    ("ego_radius", -0.25), ("dt", 0.0), ("dt", -0.05), ("v_max", float("nan")), ("max_intruders", 26),
    ("intruder_radius", (0.3, -0.15, 0.3)),
])
def test_bad_world_config_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        WorldConfig(**{field: value})


def test_more_intruders_than_slots_is_refused():
    from era.world.spawners.config import ExpertSpawnerConfig

    world = World(WorldConfig(max_intruders=3), 1, ExpertSpawner(ExpertSpawnerConfig(max_active=5)))
    with pytest.raises(ConfigError, match="max_active"):
        world.reset(np.random.default_rng(0))
    world = empty_world(1, max_intruders=1)
    with pytest.raises(InputError, match="max_intruders"):
        world.reset(np.random.default_rng(0), fixed=fixed(([5, 0, 0], [0, 0, 0], 2), ([6, 0, 0], [0, 0, 0], 2)))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_command_or_state_is_refused(bad):
    world = empty_world(2)
    world.reset(np.random.default_rng(0))
    cmd = np.zeros((2, 3))
    cmd[1, 2] = bad
    with pytest.raises(InputError, match=r"command.*index \(1, 2\)"):
        world.step(cmd)
    with pytest.raises(InputError, match="command: expected shape"):
        world.step(np.zeros((3, 3)))
    with pytest.raises(InputError, match="goal"):
        world.reset(np.random.default_rng(0), goal=[0, bad, 0])
    with pytest.raises(InputError, match="intruder position"):
        world.spawn(np.zeros(1, int), np.zeros(1, int), np.array([[bad, 0, 0]]), np.zeros((1, 3)), np.zeros(1))
