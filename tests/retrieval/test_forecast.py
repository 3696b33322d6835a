"""The forecast on an event list alone: for constant-velocity bodies and statics it is the world's own stepping."""

import numpy as np

from era.controllers.config import OracleConfig
from era.controllers.oracle import OracleController
from era.retrieval.forecast import BODY_GROUND, BODY_NONE, direction_pattern, predict, scene_from_events, search_candidates
from era.world.config import EventConfig, WorldConfig
from era.world.events import observe
from era.world.scenario import FixedIntruders
from era.world.sim import World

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
    cmds = search_candidates(scene, OracleConfig(), direction_pattern(OracleConfig()), 5.0)
    pred = predict(scene, cmds, OracleConfig(), bodies=True)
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
