import numpy as np
import pytest

from era.errors import InputError
from era.world.config import EventConfig, WorldConfig
from era.world.events import (
    EGO_VEL,
    GOAL,
    REL_POS,
    REL_VEL,
    TYPE,
    fixed_width,
    fixed_width_size,
    from_lists,
    make_observation,
    observe,
)
from era.world.sim import World
from era.world.spawners.curriculum import CurriculumSpawner
from era.world.successor import kinematic_successor
from era.world.triggers import closing_trigger, distance_trigger


def busy_state(seed=0, batch=3):
    world = World(WorldConfig(), batch, CurriculumSpawner())
    world.reset(np.random.default_rng(seed))
    for _ in range(40):
        world.step(np.tile([3.0, 1.0, 0.2], (batch, 1)))
    return world.state


def test_event_vector_layout():
    s = busy_state()
    obs = observe(s, EventConfig())
    b, k = np.argwhere(obs.intruder_mask)[0]  # the first intruder event (the ground's is checked below)
    e = obs.events[b, k]
    rel = s.intr_pos[b] - s.ego_pos[b]
    m = int(np.argmin(np.abs(np.linalg.norm(rel, axis=1) - np.linalg.norm(e[REL_POS]))))
    assert e[TYPE] == s.intr_type[b, m]
    np.testing.assert_allclose(e[REL_POS], rel[m])
    np.testing.assert_allclose(e[REL_VEL], s.intr_vel[b, m] - s.ego_vel[b])
    np.testing.assert_allclose(e[EGO_VEL], s.ego_vel[b])
    np.testing.assert_allclose(e[GOAL], s.goal[b] - s.ego_pos[b])
    assert np.all(np.linalg.norm(obs.events[..., REL_POS], axis=-1)[obs.mask] < 5.0)
    assert np.all(obs.events[~obs.mask] == 0)


def test_events_are_invariant_to_intruder_order():
    s = busy_state()
    obs = observe(s, EventConfig())
    perm = np.random.default_rng(1).permutation(s.active.shape[1])
    for name in ("intr_pos", "intr_vel", "intr_type", "active"):
        setattr(s, name, getattr(s, name)[:, perm])
    shuffled = observe(s, EventConfig())
    for b in range(obs.batch_size):
        a = sorted(map(tuple, obs.events[b][obs.mask[b]]))
        c = sorted(map(tuple, shuffled.events[b][shuffled.mask[b]]))
        assert a == c


def test_empty_event_list_is_legal():
    world = World(WorldConfig(), 2, None)
    world.reset(np.random.default_rng(0), start=[0, 0, 6])  # no intruder, and the ground out of range
    obs = observe(world.state)
    assert obs.events.shape == (2, 0, 13) and obs.mask.shape == (2, 0)
    assert obs.counts.tolist() == [0, 0]
    np.testing.assert_allclose(obs.goal_delta, world.state.goal - world.state.ego_pos)
    flat = fixed_width(obs, 4)
    assert flat.shape == (2, fixed_width_size(4)) and np.all(flat[:, : 4 * 14] == 0)


def test_semantic_trigger_sees_a_fast_intruder_beyond_the_sensing_radius():
    world = World(WorldConfig(), 1, None)
    world.reset(np.random.default_rng(0), start=[0, 0, 6], goal=[50, 0, 6])  # above the ground's 5 m trigger
    world.spawn(np.zeros(2, int), np.arange(2), np.array([[9.0, 0, 6], [9.0, 6.0, 6]]),
                np.array([[-8.0, 0, 0], [0, 0, 0]]), np.zeros(2, np.int8))
    assert observe(world.state, EventConfig()).mask.sum() == 0
    obs = observe(world.state, EventConfig(semantic_trigger="closing"))
    assert obs.mask.sum() == 1 and obs.events[0, 0, 1] == 9.0
    fired = distance_trigger(11.0), closing_trigger(2.0, 1.0, 20.0)
    assert observe(world.state, triggers=fired).mask.sum() == 2


def test_padding_and_fixed_width_keep_the_nearest():
    lists = [np.array([[0, 3, 0, 0, 0, 0, 0, 1, 0, 0, 9, 0, 0], [1, 1, 0, 0, 0, 0, 0, 1, 0, 0, 9, 0, 0]]),
             np.zeros((0, 13))]
    obs = from_lists(lists, np.array([[1.0, 0, 0], [0, 0, 0]]), np.array([[9.0, 0, 0], [1, 1, 1]]))
    assert obs.events.shape == (2, 2, 13) and obs.mask.tolist() == [[True, True], [False, False]]
    flat = fixed_width(obs, 1)
    assert flat.dtype == np.float32 and flat.shape == (2, 20)
    assert flat[0, 0] == 1 and flat[0, 1] == 1.0  # the bird at 1 m is the nearest
    assert flat[0, 13] == 1 and flat[1, 13] == 0


@pytest.mark.parametrize("events, mask, message", [
    (np.zeros((1, 2, 12)), np.ones((1, 2), bool), "events: expected shape"),
    (np.zeros((1, 2, 13)), np.ones((1, 3), bool), "mask: expected shape"),
    (np.full((1, 1, 13), np.nan), np.ones((1, 1), bool), "events: non-finite"),
    (np.ones((1, 1, 13)), np.zeros((1, 1), bool), "masked out but holds"),
    (np.full((1, 1, 13), 5.0), np.ones((1, 1), bool), "type code"),
])
def test_malformed_events_are_refused(events, mask, message):
    with pytest.raises(InputError, match=message):
        make_observation(events, mask, np.zeros((1, 3)), np.zeros((1, 3)))


def test_malformed_ego_terms_are_refused():
    with pytest.raises(InputError, match="goal_delta"):
        make_observation(np.zeros((1, 0, 13)), np.zeros((1, 0), bool), np.zeros((1, 3)), [[np.inf, 0, 0]])
    with pytest.raises(InputError, match="ego_velocity"):
        make_observation(np.zeros((2, 0, 13)), np.zeros((2, 0), bool), np.zeros((1, 3)), np.zeros((2, 3)))


def test_the_ground_is_an_event_straight_below_exactly_within_the_sensing_radius():
    from era.codes import GROUND

    world = World(WorldConfig(), 5, None)
    z = np.array([0.5, 4.99, 5.0, 7.0, -1.0])
    world.reset(np.random.default_rng(0), start=np.stack([np.zeros(5), np.zeros(5), z], 1), goal=[30, 5, 4])
    v = np.array([[1.0, 2.0, -0.5]] * 5)
    world.state.ego_vel[:] = v
    obs = observe(world.state, EventConfig())
    assert obs.mask.sum(axis=1).tolist() == [1, 1, 0, 0, 1]  # altitude below 5 m (through the ground too)
    for b in (0, 1, 4):
        e = obs.events[b, 0]
        assert e[TYPE] == GROUND
        np.testing.assert_allclose(e[REL_POS], [0, 0, -z[b]])  # the nearest ground point
        np.testing.assert_allclose(e[REL_VEL], -v[b])  # the ground is at rest
        np.testing.assert_allclose(e[EGO_VEL], v[b])
        np.testing.assert_allclose(e[GOAL], [30, 5, 4 - z[b]])
    assert obs.intruder_mask.sum() == 0
    small = observe(world.state, EventConfig(sensing_radius=2.0))
    assert small.mask.sum(axis=1).tolist() == [1, 0, 0, 0, 1]
    none = World(WorldConfig(ground=False), 1, None)
    none.reset(np.random.default_rng(0), start=[0, 0, 0.5])
    assert observe(none.state).mask.shape == (1, 0)


def test_a_ceiling_is_an_event_straight_above_and_planes_sort_with_intruders():
    from era.codes import CEILING, GROUND

    world = World(WorldConfig(ceiling=6.0), 1, None)
    world.reset(np.random.default_rng(0), start=[0, 0, 2.0], goal=[30, 0, 2])
    world.spawn(np.zeros(2, int), np.arange(2), np.array([[1.5, 0, 2.0], [0, 3.0, 2.0]]), np.zeros((2, 3)),
                np.array([0, 1], np.int8))
    obs = observe(world.state)
    assert obs.events[0, :, TYPE].tolist() == [0, GROUND, 1, CEILING]  # nearest first: 1.5, 2, 3, 4 m
    np.testing.assert_allclose(obs.events[0, 3, REL_POS], [0, 0, 4.0])
    assert obs.intruder_mask.tolist() == [[True, False, True, False]]
    flat = fixed_width(obs, 2)
    assert flat[0, 0] == 0 and flat[0, 13] == GROUND  # the fixed-width layout keeps the nearest, planes too


def test_kinematic_successor_keeps_the_ground_below_the_ego():
    world = World(WorldConfig(), 2, None)
    world.reset(np.random.default_rng(0), start=np.array([[0, 0, 1.0], [0, 0, 4.98]]), goal=[30, 5, 4])
    world.state.ego_vel[:] = [[2.0, 1.0, -1.0], [0.0, 0.0, 1.0]]
    obs = observe(world.state)
    cmd = np.array([[3.0, 1.0, -2.0], [0.0, 0.0, 1.0]])
    predicted = kinematic_successor(obs, cmd, 0.05, 10.0, 5.0)
    world.step(cmd)
    actual = observe(world.state)
    assert predicted.mask.tolist() == [[True], [False]]  # the second climbs out of range
    np.testing.assert_allclose(predicted.events[0, 0], actual.events[0, 0], atol=1e-12)  # exact: the ground is at rest


def test_plane_type_codes_are_valid_and_others_are_not():
    ev = np.zeros((1, 2, 13))
    ev[0, 0, 0], ev[0, 1, 0] = 3, 4
    assert make_observation(ev, np.ones((1, 2), bool), np.zeros((1, 3)), np.zeros((1, 3))).counts.tolist() == [2]
    ev[0, 1, 0] = 5
    with pytest.raises(InputError, match="type code"):
        make_observation(ev, np.ones((1, 2), bool), np.zeros((1, 3)), np.zeros((1, 3)))
