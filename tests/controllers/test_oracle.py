"""The privileged oracle planner: exact prediction, determinism, clearance, limits, fallback."""

from dataclasses import FrozenInstanceError, replace

import numpy as np
import pytest

from era.codes import COLLISION, SAFE, WARNING
from era.controllers import oracle as oracle_module
from era.controllers.config import OracleConfig
from era.controllers.oracle import OracleController
from era.controllers.registry import make_controller
from era.controllers.vpf import VPFController
from era.errors import ConfigError, InputError
from era.world.config import WorldConfig
from era.world.events import observe
from era.world.rollout import run_episode
from era.world.sim import FixedIntruders, World
from era.world.spawners.config import CurriculumConfig
from era.world.spawners.curriculum import CurriculumSpawner
from utils import fixed

# high above the ground, so that only the intruders matter
START, GOAL = np.array([0.0, 0.0, 10.0]), np.array([40.0, 0.0, 10.0])


def fly(controller, intruders=None, steps=1000):
    world = World(WorldConfig(), 1, None)
    return run_episode(world, controller, 0, steps, start=START, goal=GOAL, fixed=intruders)


def extreme_episode(seed=5, steps=120):
    world = World(WorldConfig(), 1, CurriculumSpawner(CurriculumConfig(profile="extreme")))
    return run_episode(world, make_controller("oracle"), seed, steps, goal=np.array([50.0, 20.0, 5.0]))


def test_registered_privileged_and_takes_a_sensing_radius():
    ctrl = make_controller("oracle")
    assert isinstance(ctrl, OracleController) and ctrl.privileged and ctrl.config.sensing_radius is None
    assert make_controller("oracle", sensing_radius=5.0).config.sensing_radius == 5.0
    assert not VPFController().privileged
    assert "never a deployable controller" in oracle_module.__doc__


def test_candidate_set_covers_directions_speeds_nominal_and_brake():
    cfg = OracleConfig()
    assert sum(cfg.ring_sizes) >= 64 and len(cfg.speeds) >= 3 and cfg.horizon >= 1.5
    world = World(WorldConfig(), 1, None)
    world.reset(np.random.default_rng(0), start=START, goal=GOAL)
    cmds = OracleController().candidates(world.truth())[0]
    assert len(cmds) == sum(cfg.ring_sizes) * len(cfg.speeds) + 3
    np.testing.assert_allclose(cmds[0], [3.0, 0.0, 0.0])  # the nominal velocity, toward the goal
    np.testing.assert_array_equal(cmds[2], 0.0)  # the brake
    assert (cmds[:, 2] > 0.5).any() and (cmds[:, 2] < -0.5).any()  # climbs and dives too


def test_truth_is_a_frozen_copy_of_the_world():
    world = World(WorldConfig(ceiling=30.0), 1, CurriculumSpawner(CurriculumConfig(profile="medium")))
    world.reset(np.random.default_rng(1))
    for _ in range(5):
        world.step(np.array([[3.0, 0.0, 0.0]]))
    truth = world.truth()
    before = truth.intr_pos.copy()
    world.step(np.array([[3.0, 0.0, 0.0]]))
    np.testing.assert_array_equal(truth.intr_pos, before)
    assert not np.array_equal(world.state.intr_pos, before)
    with pytest.raises(FrozenInstanceError):
        truth.dt = 1.0
    assert truth.active.sum() >= 2 and truth.v_max == 5.0 and truth.ground and truth.ceiling == 30.0
    assert (truth.intr_z_min[truth.active] > 0).all() and (truth.intr_z_max[truth.active] < 30.0).all()


def test_prediction_matches_the_world_step_by_step():
    """Every candidate held in a world of its own: the predicted clearance is the world's."""
    # a drone, a bird, a static and a drone climbing into the ceiling's band (the world holds it there)
    intruders = FixedIntruders(
        position=np.array([[6.0, 0.5, 10.0], [5.0, -3.0, 10.5], [8.0, 1.0, 9.0], [7.0, 2.0, 10.5]]),
        velocity=np.array([[-4.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 0.0], [-3.0, -1.0, 4.0]]),
        kind=np.array([0, 1, 2, 0], dtype=np.int8), amplitude=np.array([0.0, 0.6, 0.0, 0.0]),
        frequency=np.array([0.0, 0.8, 0.0, 0.0]))
    wcfg = WorldConfig(ceiling=12.5)
    world = World(wcfg, 1, None)
    world.reset(np.random.default_rng(0), start=START, goal=GOAL, fixed=intruders)
    for _ in range(7):  # give the ego a velocity and the bird a phase
        world.step(np.array([[2.0, 1.0, 0.5]]))
    oracle = OracleController()
    truth = world.truth()
    cmds = oracle.candidates(truth)
    pred = oracle.predict(truth, cmds)
    C = cmds.shape[1]
    copies = World(wcfg, C, None)
    copies.reset(np.random.default_rng(0), start=START, goal=GOAL, fixed=intruders)
    for _ in range(7):
        copies.step(np.tile([2.0, 1.0, 0.5], (C, 1)))
    seen = []
    for _ in range(pred.steps[-1]):
        seen.append(copies.step(cmds[0]).min_surface_distance)
    seen = np.array(seen)[pred.steps - 1]  # [K,C]
    # the intruders the oracle leaves out cannot reach the warning line: below it, the prediction is exact
    line = truth.warning_distance
    np.testing.assert_allclose(np.minimum(pred.clearance[0], line), np.minimum(seen, line), atol=2e-5)
    assert (seen < line).mean() > 0.1 and (seen < 0).any()  # near passes and collisions among the candidates
    assert pred.considered[0] == 4
    assert copies.state.intr_pos[0, 3, 2] == wcfg.ceiling - wcfg.intruder_floor  # held under the ceiling


def test_same_seed_same_episode_bit_for_bit():
    a, b = extreme_episode(), extreme_episode()
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.commands, b.commands)
    np.testing.assert_array_equal(a.outcome, b.outcome)


def test_commands_respect_v_max():
    rec = extreme_episode()
    assert np.linalg.norm(rec.commands, axis=1).max() <= 5.0 + 1e-9
    slow = run_episode(World(WorldConfig(), 1, None), OracleController(v_max=2.0), 0, 80, start=START, goal=GOAL,
                       fixed=fixed(([15.0, 0.0, 10.0], [-6.0, 0.0, 0.0], 0)))
    assert np.linalg.norm(slow.commands, axis=1).max() <= 2.0 + 1e-9


@pytest.mark.parametrize("speed", [4.0, 6.0, 8.0])
def test_keeps_clear_of_a_head_on_drone(speed):
    drone = fixed(([20.0, 0.0, 10.0], [-speed, 0.0, 0.0], 0))
    rec = fly(OracleController(), drone)
    assert rec.reached and (rec.outcome == SAFE).all()  # never within the warning line
    assert rec.engaged.sum() > 0


def test_keeps_clear_where_the_vpf_gets_a_warning():
    pair = fixed(([20.0, 0.3, 10.0], [-8.0, 0.0, 0.0], 0), ([20.0, -0.3, 10.0], [-8.0, 0.0, 0.0], 0))
    vpf, oracle = fly(VPFController(), pair), fly(OracleController(), pair)
    assert (vpf.outcome == WARNING).any()
    assert oracle.reached and (oracle.outcome == SAFE).all()
    assert oracle.min_surface.min() > vpf.min_surface.min()


def test_crash_free_through_a_burst_of_extreme_encounters():
    world = World(WorldConfig(), 1, CurriculumSpawner(CurriculumConfig(profile="extreme")))
    oracle = make_controller("oracle")
    rec = run_episode(world, oracle, 11, 200, goal=np.array([50.0, 20.0, 5.0]))
    assert not (rec.outcome == COLLISION).any()
    assert oracle.stats()["plans"] == rec.steps and oracle.stats()["no_truth"] == 0  # the runner hands it the truth


def altitudes(goal, ground, ceiling, steps=150):
    """The ego's altitude while the oracle flies toward ``goal`` with these planes in its snapshot."""
    world = World(WorldConfig(), 1, None)
    state = world.reset(np.random.default_rng(0), start=np.array([0.0, 0.0, 1.5]), goal=np.array(goal))
    oracle = OracleController()
    oracle.reset(0, 1)
    z = []
    for _ in range(steps):
        oracle.see(replace(world.truth(), ground=ground, ceiling=ceiling))
        world.step(oracle.act(observe(state)))
        z.append(state.ego_pos[0, 2])
    return np.array(z)


def test_ground_and_ceiling_count_like_intruders():
    """Given a ground and a ceiling in its snapshot, it flies through neither, whatever the goal."""
    r = WorldConfig().ego_radius
    below = altitudes([30.0, 0.0, -5.0], True, 4.0)
    above = altitudes([30.0, 0.0, 12.0], True, 4.0)
    assert (below - r > 0.9).all()  # not even within the warning line (1 m), bar rounding of the cost
    assert (4.0 - above - r > 0.9).all()
    assert altitudes([30.0, 0.0, -5.0], False, None).min() < 0.0  # blind to the ground: it dives


def test_sensing_radius_hides_far_intruders():
    world = World(WorldConfig(), 1, None)
    world.reset(np.random.default_rng(0), start=START, goal=GOAL, fixed=fixed(([9.0, 0.0, 10.0], [-6.0, 0.0, 0.0], 0)))
    truth = world.truth()
    _, seeing = OracleController().plan(truth)
    _, near_only = OracleController(sensing_radius=5.0).plan(truth)
    assert seeing["considered"][0] == 1 and near_only["considered"][0] == 0


def test_without_a_truth_snapshot_it_falls_back_to_the_vpf_and_says_so():
    world = World(WorldConfig(), 3, CurriculumSpawner(CurriculumConfig(profile="medium")))
    world.reset(np.random.default_rng(2))
    for _ in range(10):
        world.step(np.tile([3.0, 1.0, 0.0], (3, 1)))
    obs = observe(world.state)
    oracle = OracleController()
    oracle.reset(0, 3)
    np.testing.assert_array_equal(oracle.act(obs), VPFController().act(obs))
    _, traces = oracle.act_with_trace(obs)
    assert all(t["controller"] == "oracle" and t["vpf_without_truth"] is True for t in traces)
    assert oracle.stats()["no_truth"] == 6 and oracle.stats()["plans"] == 0
    oracle.see(world.truth())  # with one: a plan, and the snapshot is used only once
    cmd, traces = oracle.act_with_trace(obs)
    assert oracle.stats()["plans"] == 3 and all(t["vpf_without_truth"] is False for t in traces)
    assert np.linalg.norm(cmd, axis=1).max() <= 5.0 + 1e-9
    oracle.act(obs)
    assert oracle.stats()["no_truth"] == 9


def test_a_snapshot_of_another_batch_is_refused():
    world = World(WorldConfig(), 2, None)
    world.reset(np.random.default_rng(0))
    oracle = OracleController()
    oracle.see(world.truth())
    one = World(WorldConfig(), 1, None)
    one.reset(np.random.default_rng(0))
    with pytest.raises(InputError, match="truth"):
        oracle.act(observe(one.state))


@pytest.mark.parametrize("field,value", [("horizon", 0.0), ("check_every", 0), ("ring_sizes", (24,)),
                                         ("speeds", ()), ("discount", 1.5), ("warning_cost", -1.0),
                                         ("sensing_radius", -5.0), ("elevations_deg", (0.0, 95.0, 0, 0, 0, 0, 0))])
def test_config_refuses_bad_values_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        OracleConfig(**{field: value})
