import numpy as np
import pytest

from era.controllers.vpf import VPFController
from era.world.actions import nominal_velocity
from era.world.config import NominalConfig, WorldConfig
from era.world.events import from_lists
from era.world.rollout import run_episode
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


def ground_event(z, v=(0.0, 0.0, 0.0), goal=(10.0, 0.0, 0.0)):
    return np.array([[3, 0, 0, -z, *(-np.asarray(v)), *v, *goal]], dtype=float)


def test_ground_repulsion_pushes_up_and_the_paper_variant_ignores_it():
    from era.world.config import VPFConfig

    goal = np.array([[10.0, 0, 0]])
    for z in (0.5, 1.5, 3.0, -1.0):  # -1: through the ground, still pushed up
        obs = from_lists([ground_event(z)], np.zeros((1, 3)), goal)
        cmd, (trace,) = VPFController().act_with_trace(obs)
        up = VPFConfig().ground_gain / max(z, 0.05) ** 2
        np.testing.assert_allclose(trace["plane_repulsion"], [0, 0, up])
        np.testing.assert_allclose(cmd[0], np.array([3.0, 0, up]) * min(1.0, 5.0 / np.hypot(3.0, up)))
        paper = VPFController(VPFConfig.paper()).act(obs)
        np.testing.assert_allclose(paper, VPFController().act(from_lists([np.zeros((0, 13))], np.zeros((1, 3)), goal)))
    far = from_lists([ground_event(5.5)], np.zeros((1, 3)), goal)  # beyond the VPF's range
    np.testing.assert_allclose(VPFController().act(far), [[3.0, 0, 0]])
    ceiling = np.array([[4, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 10, 0, 0]], dtype=float)
    assert VPFController().act(from_lists([ceiling], np.zeros((1, 3)), goal))[0, 2] < -1.0  # pushed down


def test_the_deadlock_push_considers_intruders_only():
    # the goal straight below: attraction and ground repulsion cancel along the vertical, no push
    obs = from_lists([ground_event(1.5, goal=(0, 0, -1.5))], np.zeros((1, 3)), np.array([[0.0, 0, -1.5]]))
    cmd, (trace,) = VPFController().act_with_trace(obs)
    assert not trace["deadlock"] and np.allclose(trace["tangential_push"], 0)
    np.testing.assert_allclose(cmd[0, :2], 0)


def test_vpf_climbs_away_from_the_ground_and_never_touches_it():
    from era.world.config import VPFConfig

    start, goal = np.array([0.0, 0, 0.4]), np.array([40.0, 0, 0.4])  # a goal inside the warning band
    rec = run_episode(World(WorldConfig(), 1, None), VPFController(), 0, 1000, start=start, goal=goal)
    z = rec.positions[:, 2]
    assert (z - 0.25 > 0).all()  # never through it
    assert z[20] > 1.25 and z.max() < 6.0  # out of the warning band within a second, not shoved absurdly high
    paper = run_episode(World(WorldConfig(), 1, None), VPFController(VPFConfig.paper()), 0, 1000, start=start,
                        goal=goal)
    assert paper.positions[:, 2].max() == pytest.approx(0.4) and (paper.outcome == 1).all()  # it stays in the band
