"""The forecast on an event list alone: for constant-velocity bodies and statics it is the world's own stepping,
and its compiled pass (``forecast_events``) gives the NumPy forecast's numbers bit for bit."""

import numpy as np
import pytest

from conftest import needs_kernel_order
from era.controllers.oracle import OracleController
from era.forecast.config import SearchConfig
from era.forecast.kernels import forecast_events
from era.forecast.predict import BODY_CEILING, BODY_GROUND, BODY_NONE, predict, score
from era.forecast.scene import scene_from_events
from era.forecast.search import direction_pattern, search, search_candidates, search_events
from era.world.config import EventConfig, WorldConfig
from era.world.events import Observation, observe
from era.world.probe import engaged_observations
from era.world.scenario import FixedIntruders
from era.world.sim import World

pytestmark = pytest.mark.every_dispatch  # run again under another CPU's dispatch (tests/test_portability.py)

START, GOAL = np.array([0.0, 0.0, 2.0]), np.array([40.0, 0.0, 2.0])
# two drones on straight lines and a static, all inside the 5 m sensing radius, near the ground
INTRUDERS = FixedIntruders(
    position=np.array([[4.0, 0.5, 2.2], [3.0, -2.5, 1.6], [3.5, 1.5, 2.0]]),
    velocity=np.array([[-3.0, 0.0, 0.0], [0.0, 2.0, -0.5], [0.0, 0.0, 0.0]]),
    kind=np.array([0, 0, 2], dtype=np.int8), amplitude=np.zeros(3), frequency=np.zeros(3))


def _world(batch):
    world = World(WorldConfig(), batch, None)
    world.reset(np.random.default_rng(0), start=START, goal=GOAL, fixed=INTRUDERS)
    for _ in range(3):  # give the ego a velocity
        world.step(np.tile([2.0, 0.5, -0.3], (batch, 1)))
    return world


def test_forecast_from_events_is_the_worlds_stepping_for_straight_bodies_and_statics():
    world = _world(1)
    obs = observe(world.state, EventConfig())
    assert obs.intruder_mask.sum() == 3  # every body is listed, and so is the ground
    scene = scene_from_events(obs)
    np.testing.assert_allclose(scene.ego_z, world.state.ego_pos[:, 2])  # from the ground event
    cmds = search_candidates(scene.goal_delta, scene.ego_vel, SearchConfig(), direction_pattern(SearchConfig()), 5.0)
    pred = predict(scene, cmds, SearchConfig(), bodies=True)
    C = cmds.shape[1]
    copies = _world(C)
    seen = np.array([copies.step(cmds[0]).min_surface_distance for _ in range(pred.steps[-1])])[pred.steps - 1]
    line = WorldConfig().warning_distance  # bodies left out cannot reach the warning line: below it, exact
    np.testing.assert_allclose(np.minimum(pred.clearance[0], line), np.minimum(seen, line), atol=2e-5)
    assert (seen < line).mean() > 0.1 and (seen < 0).any()
    # the first contact names the body the world met
    time, body = pred.contact()
    hit = np.isfinite(time[0])
    assert hit.any() and (body[0][hit] != BODY_NONE).all() and (body[0][~hit] == BODY_NONE).all()
    down = np.argmin(cmds[0, :, 2])  # straight down: the ground
    assert body[0, down] == BODY_GROUND


def test_forecast_is_the_oracles_when_the_truth_is_what_the_list_says():
    """Without oscillation and within the sensing radius, the oracle's truth and the event list agree."""
    world = _world(1)
    oracle = OracleController(sensing_radius=5.0)
    truth = world.truth()
    cmds = oracle.candidates(truth)
    exact = oracle.predict(truth, cmds)
    listed = predict(scene_from_events(observe(world.state, EventConfig())), cmds, oracle.config)
    np.testing.assert_allclose(listed.clearance, exact.clearance, atol=1e-5)


def test_without_a_ground_event_the_ego_is_put_at_the_sensing_radius():
    world = World(WorldConfig(), 1, None)
    world.reset(np.random.default_rng(0), start=np.array([0.0, 0.0, 20.0]), goal=GOAL, fixed=INTRUDERS)
    scene = scene_from_events(observe(world.state, EventConfig()))
    assert scene.ego_z[0] == EventConfig().sensing_radius and not scene.active.any()


def _rows(obs, rows):
    return Observation(obs.events[rows], obs.mask[rows], obs.ego_velocity[rows], obs.goal_delta[rows])


@needs_kernel_order
@pytest.mark.parametrize("world", [WorldConfig(), WorldConfig(ceiling=4.0, ego_radius=0.4)], ids=["ground", "ceiling"])
@pytest.mark.parametrize("config", [SearchConfig(), SearchConfig(margin=0.2, check_every=3, smoothness_cost=0.5,
                                                                 discount=0.8)], ids=["default", "margin"])
def test_the_compiled_forecast_is_the_numpy_forecast_bit_for_bit(world, config):
    obs = engaged_observations(96, 3, "extreme")
    rng = np.random.default_rng(0)
    pattern = direction_pattern(config)
    cmds = search_candidates(obs.goal_delta, obs.ego_velocity, config, pattern, world.v_max)
    cmds = np.concatenate([cmds[:, :40], rng.normal(0.0, 3.0, (96, 20, 3))], axis=1)  # unclipped ones too
    prev = rng.normal(0.0, 2.0, (96, 3))
    for rows in (np.arange(96), np.arange(1, 96, 7), np.array([4])):  # the reach bound is over the rows scored together
        scene = scene_from_events(_rows(obs, rows), world)
        pred = predict(scene, cmds[rows], config, world.v_max, bodies=True)
        safety, cost = score(scene, pred, cmds[rows], cmds[rows, 0], config, prev[rows])
        time, body = pred.contact()
        fast = forecast_events(obs, rows, cmds[rows], cmds[rows, 0], config, world.v_max, world, prev=prev[rows])
        for name, want, got in (("safety", safety, fast.safety), ("cost", cost, fast.cost),
                                ("min_clearance", pred.min_clearance, fast.min_clearance),
                                ("contact_time", time, fast.contact_time), ("contact_body", body, fast.contact_body),
                                ("considered", pred.considered, fast.considered), ("ego_z", scene.ego_z, fast.ego_z)):
            np.testing.assert_array_equal(got, want, err_msg=name)
        assert (body >= 0).any() and (body == BODY_GROUND).any()  # bodies and the planes are all met
        assert world.ceiling is None or (body == BODY_CEILING).any()


@needs_kernel_order
def test_the_planners_search_is_the_oracles_search_on_the_event_scene():
    config = SearchConfig()
    obs = engaged_observations(48, 5, "medium")
    rows = np.arange(48)
    want, want_info = search(scene_from_events(obs), config, direction_pattern(config), 5.0)
    got, info = search_events(obs, rows, config, direction_pattern(config), 5.0)
    np.testing.assert_array_equal(got, want)
    for key in want_info:
        np.testing.assert_array_equal(info[key], want_info[key], err_msg=key)
