import numpy as np

from era.actions import nominal_velocity
from era.config import NominalConfig, WorldConfig
from era.controllers.vpf import VPFController
from era.events import from_lists
from era.rollout import run_episode
from era.world.sim import World
from utils import fixed

START, GOAL = np.array([0.0, 0.0, 1.5]), np.array([40.0, 0.0, 1.5])


def fly(intruders=None, steps=1000):
    world = World(WorldConfig(), 1, None)
    return run_episode(world, VPFController(), 0, steps, start=START, goal=GOAL, fixed=intruders)


def test_reaches_the_goal_with_no_intruders():
    rec = fly()
    assert rec.reached and rec.engaged.sum() == 0
    assert rec.steps < 1.2 * (40 - 2) / 3.0 / 0.05  # about the nominal 3 m/s all the way


def test_clears_a_single_head_on_intruder():
    for speed in (0.0, 2.0, 4.0):  # static-like, slow and fast drone straight down the path
        rec = fly(fixed(([20.0, 0.0, 1.5], [-speed, 0.0, 0.0], 0)))
        assert rec.reached, speed
        assert rec.min_surface.min() > 0.0, speed  # never touched
        assert rec.engaged.sum() > 0


def test_free_space_command_is_the_nominal_velocity():
    goal_delta = np.array([[30.0, 40.0, 0.0], [1.0, 0.0, 0.0]])
    obs = from_lists([np.zeros((0, 13))] * 2, np.zeros((2, 3)), goal_delta)
    cmd = VPFController().act(obs)
    np.testing.assert_allclose(cmd, nominal_velocity(goal_delta, NominalConfig()))
    np.testing.assert_allclose(np.linalg.norm(cmd, axis=1), [3.0, 1.0])  # slowed inside 3 m


def test_repulsion_points_away_and_trace_explains_it():
    ev = np.array([[0, 1.0, 1.0, 0, 0, 0, 0, 0, 0, 0, 10.0, 0, 0]])
    obs = from_lists([ev], np.zeros((1, 3)), np.array([[10.0, 0, 0]]))
    cmd, (trace,) = VPFController().act_with_trace(obs)
    rep = np.array(trace["events"][0]["repulsion"])
    assert rep[0] < 0 and rep[1] < 0  # away from the intruder at (+1, +1)
    np.testing.assert_allclose(np.linalg.norm(rep), 15.0 / 2.0)
    assert np.linalg.norm(cmd) <= 5.0 + 1e-9
    np.testing.assert_allclose(trace["command"], cmd[0])


def test_coincident_intruder_gives_a_finite_bounded_command():
    ev = np.zeros((2, 13))
    ev[1, 0] = 1
    obs = from_lists([ev], np.zeros((1, 3)), np.array([[10.0, 0, 0]]))
    cmd = VPFController().act(obs)
    assert np.isfinite(cmd).all() and np.linalg.norm(cmd) <= 5.0 + 1e-9
