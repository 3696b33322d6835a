import numpy as np
import pytest

from era.codes import BIRD, DRONE
from era.errors import ConfigError
from era.forecast.config import SearchConfig
from era.forecast.predict import manoeuvre_positions
from era.forecast.scene import scene_from_truth
from era.world.config import WorldConfig
from era.world.sim import World
from era.world.spawners.config import ManoeuvreConfig
from era.world.spawners.manoeuvre import ManoeuvreSpawner
from era.world.spawners.registry import BLOCKS, make_spawner

FORWARD = np.array([3.0, 0.0, 0.0])


def fly(seed, steps, batch=4, world=None, config=None, block="manoeuvre"):
    """A manoeuvre world flown straight ahead: the base velocities [T,B,M,3] after every step, whether
    each slot manoeuvred then [T,B,M] and its intruder's age [T,B,M], and the world."""
    w = World(world or WorldConfig(), batch, ManoeuvreSpawner(config) if config else make_spawner(block))
    w.reset(np.random.default_rng(seed))
    vels, on, age = [], [], []
    for _ in range(steps):
        w.step(np.tile(FORWARD, (batch, 1)))
        vels.append(w.state.intr_base_vel.copy())
        on.append(w.state.manoeuvre.on.copy())
        age.append(w.state.intr_age.copy())
    return np.stack(vels), np.stack(on), np.stack(age), w


def test_manoeuvre_and_gust_are_benchmark_blocks_that_steer_drones_and_birds():
    assert {"manoeuvre", "gust"} <= set(BLOCKS)
    for block, kind in (("manoeuvre", DRONE), ("gust", BIRD)):
        *_, w = fly(2, 60, block=block)
        s = w.state
        assert s.manoeuvre.on.any() and (s.intr_type[s.manoeuvre.on] == kind).all()
        assert (s.intr_amp[s.manoeuvre.on] == 0).all()  # a steered bird drops its sine


def test_manoeuvres_are_seeded():
    a, _, _, wa = fly(3, 120)
    b, _, _, wb = fly(3, 120)
    c, _, _, _ = fly(4, 120)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(wa.state.intr_pos, wb.state.intr_pos)
    assert not np.array_equal(a, c)
    assert wa.state.manoeuvre.on.any() and (wa.state.manoeuvre.turn_rate != 0).any()  # some drones turn


def test_a_manoeuvring_drone_keeps_its_turn_rate_and_acceleration_limits():
    cfg = ManoeuvreConfig(max_turn_rate_deg=30.0, max_accel=1.5)
    dt = WorldConfig().dt
    vels, on, age, w = fly(0, 300, world=WorldConfig(ground=False), config=cfg)  # no ground: the manoeuvre alone
    prev, cur = vels[:-1], vels[1:]
    same = on[:-1] & on[1:] & np.isclose(age[1:], age[:-1] + dt)  # the same manoeuvring drone, a step on
    heading = np.arctan2(cur[..., 1], cur[..., 0]) - np.arctan2(prev[..., 1], prev[..., 0])
    heading = np.abs((heading + np.pi) % (2 * np.pi) - np.pi)
    speed_prev, speed_cur = np.linalg.norm(prev, axis=-1), np.linalg.norm(cur, axis=-1)
    moving = same & (speed_prev > 0)
    assert moving.sum() > 1000
    assert heading[moving].max() <= np.deg2rad(30.0) * dt + 1e-9
    assert np.abs(speed_cur - speed_prev)[moving].max() <= 1.5 * dt + 1e-9
    lo, hi = w.spawner.traffic.config.speed
    on = w.state.manoeuvre.on
    speed = np.linalg.norm(w.state.intr_base_vel[on], axis=-1)
    assert ((speed >= lo - 1e-9) & (speed <= hi + 1e-9)).all()


@pytest.mark.parametrize("block", ["manoeuvre", "gust"])
def test_the_oracles_forecast_steps_a_manoeuvring_intruder_exactly_as_the_world_does(block):
    *_, w = fly(1, 90, batch=16, block=block)  # with the ground: intruders held in their altitude band
    truth = w.truth()
    scene = scene_from_truth(truth)
    n = int(round(SearchConfig().horizon / w.config.dt))
    predicted = manoeuvre_positions(scene, n)  # relative to the ego now
    ego0, age0 = truth.ego_pos.copy(), w.state.intr_age.copy()
    on = truth.manoeuvre.on
    for j in range(n):
        w.step(np.tile(FORWARD, (w.batch_size, 1)))
        kept = on & w.state.active & np.isclose(w.state.intr_age, age0 + (j + 1) * w.config.dt)  # not respawned
        actual = w.state.intr_pos - ego0[:, None, :]
        np.testing.assert_allclose(predicted[:, j][kept], actual[kept], rtol=0, atol=1e-9)
    assert kept.sum() >= 3 and (truth.manoeuvre.turn_rate[kept] != 0).any()


def test_manoeuvre_settings_are_validated_with_the_field_named():
    with pytest.raises(ConfigError, match="segment_s"):
        ManoeuvreConfig(segment_s=(1.0, 3.0))  # the oracle's horizon would hold two switches
    with pytest.raises(ConfigError, match="max_turn_rate_deg"):
        ManoeuvreConfig(max_turn_rate_deg=0.0)
    with pytest.raises(ConfigError, match="profile"):
        ManoeuvreConfig(profile="nightmare")
    with pytest.raises(ConfigError, match="kind"):
        ManoeuvreConfig(kind="static")


def chase(seed, steps, batch=8, world=None):
    """A pursuit world flown straight ahead, and each step's pursuit flags and base velocities."""
    w = World(world or WorldConfig(), batch, make_spawner("pursuit"))
    w.reset(np.random.default_rng(seed))
    on, vels, age = [], [], []
    for _ in range(steps):
        w.step(np.tile(FORWARD, (batch, 1)))
        on.append(w.state.pursuit.on.copy() if w.state.pursuit is not None else np.zeros_like(w.state.active))
        vels.append(w.state.intr_base_vel.copy())
        age.append(w.state.intr_age.copy())
    return np.stack(on), np.stack(vels), np.stack(age), w


def test_pursuers_turn_toward_the_ego_within_their_limit_slower_than_it_can_fly():
    assert "pursuit" in BLOCKS
    on, vels, age, w = chase(0, 200, world=WorldConfig(ground=False))
    dt, v_max = w.config.dt, w.config.v_max
    same = on[:-1] & on[1:] & np.isclose(age[1:], age[:-1] + dt)
    assert same.sum() > 200
    prev, cur = vels[:-1][same], vels[1:][same]
    cos = np.einsum("nk,nk->n", prev, cur) / (np.linalg.norm(prev, axis=1) * np.linalg.norm(cur, axis=1))
    assert np.arccos(np.clip(cos, -1, 1)).max() <= np.deg2rad(45.0) * dt + 1e-9
    speed = np.linalg.norm(cur, axis=1)
    assert speed.max() <= v_max + 1e-9
    np.testing.assert_allclose(speed, np.linalg.norm(prev, axis=1), atol=1e-9)  # a constant speed
    again, *_ = chase(0, 200, world=WorldConfig(ground=False))
    np.testing.assert_array_equal(on, again)  # seeded


def test_the_oracles_forecast_steps_a_pursuer_along_the_candidates_path_exactly_as_the_world_does():
    from era.forecast.predict import predict, pursuit_positions

    *_, w = chase(3, 20)
    truth = w.truth()
    assert truth.pursuit is not None and truth.pursuit.on.any()
    scene = scene_from_truth(truth)
    cfg = SearchConfig()
    pred = predict(scene, np.tile(FORWARD, (w.batch_size, 1, 1)), cfg)  # every step checked: check_every 1
    assert cfg.check_every == 1
    slots = np.argsort(~truth.pursuit.on, axis=1, kind="stable")[:, :int(truth.pursuit.on.sum(axis=1).max())]
    predicted = pursuit_positions(scene, slots, pred.ego)[:, :, 0]  # [B,N,P,3], the one candidate
    chasing = np.take_along_axis(truth.pursuit.on, slots, axis=1)
    ego0, age0 = truth.ego_pos.copy(), w.state.intr_age.copy()
    for j in range(len(pred.steps)):
        w.step(np.tile(FORWARD, (w.batch_size, 1)))
        np.testing.assert_allclose(w.state.ego_pos - ego0, pred.ego[:, j, 0], atol=1e-9)
        alive = np.take_along_axis(w.state.active & np.isclose(w.state.intr_age, age0 + (j + 1) * w.config.dt),
                                   slots, axis=1) & chasing
        actual = np.take_along_axis(w.state.intr_pos, slots[..., None], axis=1) - ego0[:, None, :]
        np.testing.assert_allclose(predicted[:, j][alive], actual[alive], rtol=0, atol=1e-9)
    assert alive.sum() >= 2


def test_a_scenario_intruder_can_manoeuvre_or_pursue_and_every_behaviour_field_is_checked():
    from era.errors import InputError
    from era.world.scenario import parse_scenario

    def scenario(**intruder):
        return {"start": [0, 0, 3], "goal": [40, 0, 3], "intruders": [
            {"type": "drone", "position": [20, 2, 3], "velocity": [-4, 0, 0], **intruder}]}

    turn = parse_scenario(scenario(behaviour="manoeuvre", turn_at=1.0, turn_rate_deg=30, turn_for=2.0, accel=0.5))
    chase = parse_scenario(scenario(behaviour="pursuit", turn_rate_deg=40, speed=3.0))
    for sc, flag in ((turn, "manoeuvre"), (chase, "pursuit")):
        w = World(WorldConfig(), 2, None)
        w.reset(np.random.default_rng(0), sc.start, sc.goal, sc.intruders)
        assert getattr(w.state, flag).on[:, 0].all()
    w = World(WorldConfig(), 1, None)
    w.reset(np.random.default_rng(0), turn.start, turn.goal, turn.intruders)
    headings = []
    for _ in range(100):  # 1 s straight, 2 s turning at 30 deg/s, then straight on
        w.step(np.zeros((1, 3)))
        v = w.state.intr_base_vel[0, 0]
        headings.append(np.degrees(np.arctan2(v[1], v[0])))
    turned = np.abs(np.diff(headings))
    assert turned[:18].max() < 1e-9 and np.isclose(turned[25:55], 30 * w.config.dt).all() and turned[65:].max() < 1e-9
    for bad, field in ((dict(behaviour="loop"), "behaviour"), (dict(behaviour="pursuit", speed=3.0), "turn_rate_deg"),
                       (dict(behaviour="pursuit", turn_rate_deg=40, speed=99.0), "speed"),
                       (dict(behaviour="manoeuvre", turn_at=-1.0, turn_rate_deg=30, turn_for=1.0), "turn_at"),
                       (dict(behaviour="straight", speed=2.0), "takes no"), (dict(speed=2.0), "takes no")):
        with pytest.raises(InputError, match=field):
            parse_scenario(scenario(**bad))
    with pytest.raises(InputError, match="static"):
        parse_scenario({"start": [0, 0, 3], "goal": [40, 0, 3], "intruders": [
            {"type": "static", "position": [20, 2, 3], "behaviour": "pursuit", "turn_rate_deg": 40, "speed": 3.0}]})
