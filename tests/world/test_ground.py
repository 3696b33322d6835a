"""The ground (z = 0) and the optional ceiling: bodies for the ego, bounds for the intruders."""

import numpy as np
import pytest

from era.codes import COLLISION, SAFE, STATIC, WARNING
from era.controllers.base import Controller
from era.errors import ConfigError, InputError
from era.world.config import WorldConfig
from era.world.rollout import run_episode
from era.world.scenario import parse_scenario
from era.world.sim import World
from era.world.spawners.config import CurriculumConfig, ExpertSpawnerConfig
from era.world.spawners.curriculum import CurriculumSpawner
from era.world.spawners.expert import ExpertSpawner
from utils import empty_world


class Constant(Controller):
    """Commands one fixed velocity (m/s), whatever it sees."""

    name = "constant"

    def __init__(self, velocity):
        self.velocity = np.asarray(velocity, dtype=float)

    def _act(self, obs):
        return np.tile(self.velocity, (obs.batch_size, 1))


def expected_outcome(z, r=0.25, warning=1.0, ceiling=None):
    gap = z - r if ceiling is None else np.minimum(z - r, ceiling - z - r)
    return np.where(gap < 0, COLLISION, np.where(gap < warning, WARNING, SAFE))


def test_a_diving_controller_flies_through_the_ground_and_every_step_below_is_a_collision():
    rec = run_episode(empty_world(1), Constant([1.0, 0.0, -5.0]), 0, 200, start=np.array([0.0, 0, 1.5]),
                      goal=np.array([100.0, 0, 1.5]))
    z = rec.positions[1:, 2]
    assert z.min() < -10.0  # the ground does not stop the ego: physics stays simple
    below = z - 0.25 < 0
    assert below.sum() > 150 and (rec.outcome[below] == COLLISION).all()
    np.testing.assert_array_equal(rec.outcome, expected_outcome(z))  # every step: collision / warning / safe
    near = (z - 0.25 >= 0) & (z - 0.25 < 1.0)
    assert near.any() and (rec.outcome[near] == WARNING).all()  # within the warning distance of it
    np.testing.assert_allclose(rec.min_surface, z - 0.25)  # the ground is the only body
    assert np.isinf(rec.min_centre).all()  # min_centre_distance stays about intruders
    assert rec.engaged[below | near].all()  # a warning or collision step is always an engaged step


def test_the_ground_can_be_switched_off_and_a_ceiling_switched_on():
    rec = run_episode(empty_world(1, ground=False), Constant([0.0, 0.0, -5.0]), 0, 100,
                      start=np.array([0.0, 0, 1.5]), goal=np.array([100.0, 0, 1.5]))
    assert rec.positions[-1, 2] < -20 and (rec.outcome == SAFE).all()  # the old, groundless world
    rec = run_episode(empty_world(1, ceiling=6.0), Constant([0.0, 0.0, 5.0]), 0, 100,
                      start=np.array([0.0, 0, 3.0]), goal=np.array([100.0, 0, 3.0]))
    z = rec.positions[1:, 2]
    assert z.max() > 6.0
    np.testing.assert_array_equal(rec.outcome, expected_outcome(z, ceiling=6.0))
    assert (rec.outcome[z + 0.25 > 6.0] == COLLISION).all() and (rec.outcome == WARNING).any()


def test_step_outcome_reports_planes_and_intruders_apart():
    world = empty_world(2, ceiling=10.0)
    world.reset(np.random.default_rng(0), start=np.array([[0, 0, 2.0], [0, 0, 9.0]]), goal=[50, 0, 5])
    world.spawn(np.array([0, 1]), np.zeros(2, int), np.array([[3.0, 0, 2.0], [30.0, 0, 9.0]]), np.zeros((2, 3)),
                np.zeros(2, np.int8))
    out = world.step(np.zeros((2, 3)))
    np.testing.assert_allclose(out.plane_distance, [2.0 - 0.25, 10.0 - 9.0 - 0.25])
    np.testing.assert_allclose(out.intruder_surface_distance, [3.0 - 0.55, 30.0 - 0.55])
    np.testing.assert_allclose(out.min_surface_distance, [1.75, 0.75])
    np.testing.assert_allclose(out.min_centre_distance, [3.0, 30.0])
    assert out.outcome.tolist() == [SAFE, WARNING]


@pytest.mark.parametrize("profile", ["medium", "extreme"])
def test_intruders_never_go_below_the_floor_in_a_long_curriculum_rollout(profile):
    cfg = WorldConfig()
    world = World(cfg, 4, CurriculumSpawner(CurriculumConfig(profile=profile)))
    world.reset(np.random.default_rng(3))
    # the ego hugs the ground, then dives through it: encounters keep aiming at it
    commands = [np.tile([3.0, 1.0, -0.1], (4, 1))] * 300 + [np.tile([3.0, 0.0, -1.0], (4, 1))] * 300
    lowest = np.inf
    for cmd in commands:
        world.step(cmd)
        s = world.state
        moving = s.active & (s.intr_type != STATIC)
        static = s.active & (s.intr_type == STATIC)
        assert (s.intr_pos[..., 2][moving] >= cfg.intruder_floor - 1e-12).all()
        assert (s.intr_pos[..., 2][static] >= s.intr_radius[static] - 1e-12).all()  # statics stand on the ground
        lowest = min(lowest, s.intr_pos[..., 2][moving].min(initial=np.inf))
    assert lowest == pytest.approx(cfg.intruder_floor)  # some did press against it: the clamp was exercised
    assert world.state.ego_pos[:, 2].max() < -5.0


def test_expert_spawner_keeps_intruders_above_the_floor_and_statics_on_the_ground():
    world = World(WorldConfig(), 8, ExpertSpawner(ExpertSpawnerConfig(type_probs=(0.4, 0.3, 0.3))))
    world.reset(np.random.default_rng(0), start=[0, 0, 0.3], goal=[200, 0, 0.3])
    for _ in range(400):
        world.step(np.tile([5.0, 0.0, 0.0], (8, 1)))
        s = world.state
        lo = np.where(s.intr_type == STATIC, s.intr_radius, 0.5)
        assert (s.intr_pos[..., 2][s.active] >= lo[s.active] - 1e-12).all()


def test_an_intruder_driven_into_the_floor_slides_along_it():
    world = empty_world(1, ceiling=8.0)
    world.reset(np.random.default_rng(0), start=[0, 0, 3])
    world.spawn(np.zeros(3, int), np.arange(3), np.array([[10, 0, 1.0], [20, 0, 7.0], [30, 0, -4.0]]),
                np.array([[1.0, 0, -2.0], [0, 1.0, 3.0], [0, 0, 0]]), np.array([0, 1, 2], np.int8))
    s = world.state
    assert s.intr_pos[0, 2, 2] == pytest.approx(0.30)  # spawned into the ground: stood on it
    for _ in range(40):  # 2 s
        world.step(np.zeros((1, 3)))
    np.testing.assert_allclose(s.intr_pos[0, 0], [12.0, 0, 0.5])  # held at the floor, still moving on
    np.testing.assert_allclose(s.intr_vel[0, 0], [1.0, 0, 0])
    np.testing.assert_allclose(s.intr_pos[0, 1], [20, 2.0, 8.0 - 0.5])  # and below the ceiling
    np.testing.assert_allclose(s.intr_vel[0, 1], [0, 1.0, 0])


@pytest.mark.parametrize("field, value", [("ceiling", 0.5), ("ceiling", float("nan")), ("intruder_floor", -1.0),
                                          ("ground", "yes")])
def test_bad_ground_config_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        WorldConfig(**{field: value})


@pytest.mark.parametrize("data, world, message", [
    ({"start": [0, 0, 1.5], "goal": [9, 0, 2], "intruders": [
        {"type": "drone", "position": [5, 0, 1]}, {"type": "bird", "position": [6, 0, 2]},
        {"type": "drone", "position": [7, 0, -1]}]}, None, r"intruders\[2\]\.position: z = -1 is below the ground"),
    ({"start": [0, 0, 1.5], "goal": [9, 0, 2], "intruders": [{"type": "bird", "position": [5, 0, 0.3]}]}, None,
     r"intruders\[0\]\.position: z = 0.3 is below the ground .*0.5 m"),
    ({"start": [0, 0, 1.5], "goal": [9, 0, 2], "intruders": [{"type": "static", "position": [5, 0, 0.2]}]}, None,
     r"intruders\[0\]\.position: z = 0.2 is below the ground .*0.3 m"),
    ({"start": [0, 0, 0.1], "goal": [9, 0, 2], "intruders": []}, None, "start: z = 0.1 is below the ground"),
    ({"start": [0, 0, 1.5], "goal": [9, 0, -3], "intruders": []}, None, "goal: z = -3 is below the ground"),
    ({"start": [0, 0, 1.5], "goal": [9, 0, 7], "intruders": []}, WorldConfig(ceiling=6.0),
     "goal: z = 7 is above the ceiling"),
    ({"start": [0, 0, 1.5], "goal": [9, 0, 2], "intruders": [{"type": "drone", "position": [5, 0, 5.8]}]},
     WorldConfig(ceiling=6.0), r"intruders\[0\]\.position: z = 5.8 is above the ceiling"),
])
def test_scenarios_below_the_ground_are_refused_naming_the_field(data, world, message):
    with pytest.raises(InputError, match=message):
        parse_scenario(data, world=world)


def test_scenario_below_ground_is_fine_in_a_groundless_world():
    data = {"start": [0, 0, -2], "goal": [9, 0, -1], "intruders": [{"type": "drone", "position": [5, 0, -1]}]}
    assert parse_scenario(data, world=WorldConfig(ground=False)).start[2] == -2
