"""The tracker: each intruder of the event list kept step to step, filtered, coasted through missed detections."""

import ast
from pathlib import Path

import numpy as np
import pytest

import era.forecast.tracker as tracker_module
from era.codes import BIRD, DRONE, GROUND, STATIC
from era.errors import ConfigError
from era.forecast.config import TrackerConfig
from era.forecast.tracker import Tracker, gated_pairs
from era.world.config import PERCEPTION_PRESETS
from era.world.events import from_lists

pytestmark = pytest.mark.every_dispatch  # run again under another CPU's dispatch (tests/test_portability.py)

DT = 0.05


def _event(kind, rel_pos, abs_vel, ego_vel, goal=(20.0, 0.0, 0.0)):
    """One event row as the world lists it: Δp, Δv = v − v_ego, v_ego, Δg."""
    ego_vel = np.asarray(ego_vel, float)
    return [kind, *rel_pos, *(np.asarray(abs_vel, float) - ego_vel), *ego_vel, *goal]


def _flight(bodies, steps, ego_vel=(2.0, 0.0, 0.0), seen=None):
    """Observations of ``bodies`` (kind, start position relative to the ego's start, velocity) over ``steps``,
    the ego flying at ``ego_vel``; ``seen(t, i)`` says whether body i is listed at step t."""
    ego_vel = np.asarray(ego_vel, float)
    out = []
    for t in range(steps):
        ego = ego_vel * DT * t
        rows = [_event(kind, np.asarray(p, float) + np.asarray(v, float) * DT * t - ego, v, ego_vel)
                for i, (kind, p, v) in enumerate(bodies) if seen is None or seen(t, i)]
        out.append(from_lists([np.array(rows).reshape(-1, 13)], ego_vel[None], np.array([[20.0, 0, 0]])))
    return out


def _true_rel(body, t, ego_vel=(2.0, 0.0, 0.0)):
    _, p, v = body
    return np.asarray(p, float) + np.asarray(v, float) * DT * t - np.asarray(ego_vel, float) * DT * t


def test_a_straight_body_is_listed_where_it_is():
    body = (DRONE, [3.0, 1.0, 0.0], [-1.0, 0.5, 0.0])
    tr = Tracker(dt=DT)
    for t, obs in enumerate(_flight([body], 30)):
        out = tr.step(obs).observation
    np.testing.assert_allclose(out.events[0, 0, 1:4], _true_rel(body, 29), atol=1e-9)
    np.testing.assert_allclose(out.events[0, 0, 4:7] + out.ego_velocity[0], body[2], atol=1e-9)


def test_a_dropped_detection_keeps_its_body_on_its_track():
    body = (BIRD, [3.0, 0.0, 1.0], [-2.0, 0.0, 0.0])
    tr = Tracker(dt=DT)
    flight = _flight([body], 20, seen=lambda t, i: not 8 <= t < 12)  # four missed steps
    for t, obs in enumerate(flight):
        listed = tr.step(obs)
        if t == 11:  # the fourth missed step: still listed, coasted along its velocity, with a grown radius
            assert obs.mask.sum() == 0 and listed.observation.intruder_mask.sum() == 1 and listed.coasting[0, 0]
            np.testing.assert_allclose(listed.observation.events[0, 0, 1:4], _true_rel(body, 11), atol=1e-6)
            assert listed.uncertainty[0, 0] == pytest.approx(4 * TrackerConfig().radius_growth)
    assert not listed.coasting.any() and listed.uncertainty[0, 0] == 0.0
    assert tr.tracks().hits[0].max() == 16 and tr.tracks().alive[0].sum() == 1  # one track all along


def test_a_stale_track_is_deleted_after_coasting_its_steps():
    cfg = TrackerConfig(coast_steps=5)
    body = (DRONE, [2.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    tr = Tracker(cfg, dt=DT)
    for t, obs in enumerate(_flight([body], 12, seen=lambda t, i: t < 4)):
        listed = tr.step(obs)
        assert listed.observation.intruder_mask.sum() == (1 if t < 4 + 5 else 0), t


def test_a_phantom_seen_once_is_listed_once_and_never_coasts():
    tr = Tracker(dt=DT)
    flight = _flight([(DRONE, [1.5, 0.5, 0.0], [1.0, 0.0, 0.0])], 3, seen=lambda t, i: t == 0)
    assert [int(tr.step(obs).observation.intruder_mask.sum()) for obs in flight] == [1, 0, 0]
    assert not tr.tracks().alive.any()


def test_detections_are_advanced_by_the_sensors_latency():
    body = (DRONE, [3.0, 0.0, 0.0], [-1.0, 1.0, 0.0])
    tr = Tracker(TrackerConfig(latency=3), dt=DT)
    obs = _flight([body], 1)[0]
    out = tr.step(obs).observation
    np.testing.assert_allclose(out.events[0, 0, 1:4], obs.events[0, 0, 1:4] + np.array(body[2]) * 3 * DT)
    assert TrackerConfig.for_sensor(PERCEPTION_PRESETS["degraded"]).latency == 3
    assert TrackerConfig.for_sensor(None) == TrackerConfig()


def test_two_crossing_bodies_keep_their_tracks_and_types_never_mix():
    a = (DRONE, [3.0, -0.3, 0.0], [0.0, 1.0, 0.0])
    b = (DRONE, [3.0, 0.3, 0.0], [0.0, -1.0, 0.0])
    s = (STATIC, [3.0, 0.0, 0.05], [0.0, 0.0, 0.0])
    tr = Tracker(dt=DT)
    for obs in _flight([a, b, s], 12):  # they pass within centimetres at step 6
        tr.step(obs)
    state = tr.tracks()
    alive = np.flatnonzero(state.alive[0])
    assert len(alive) == 3 and sorted(state.kind[0, alive]) == [DRONE, DRONE, STATIC]
    vy = {int(np.sign(state.velocity[0, i, 1])) for i in alive if state.kind[0, i] == DRONE}
    assert vy == {-1, 1} and state.hits[0, alive].tolist() == [12, 12, 12]


def test_gnn_takes_the_cheaper_assignment_where_the_gates_overlap():
    cost = np.array([[[1.0, 2.0], [1.5, 10.0]]])
    rows, tracks, dets = gated_pairs(cost, np.ones_like(cost, bool))
    assert sorted(zip(tracks.tolist(), dets.tolist())) == [(0, 1), (1, 0)]  # 2 + 1.5 beats 1 + 10


def test_rows_are_independent_and_reset_forgets():
    body = (DRONE, [3.0, 0.0, 0.0], [-1.0, 0.0, 0.0])
    one = _flight([body], 5)
    empty = from_lists([np.zeros((0, 13))], np.array([[2.0, 0, 0]]), np.array([[20.0, 0, 0]]))
    tr = Tracker(dt=DT)
    tr.reset(2)
    for obs in one:
        both = from_lists([obs.events[0][obs.mask[0]], np.zeros((0, 13))], np.repeat(obs.ego_velocity, 2, 0),
                          np.repeat(obs.goal_delta, 2, 0))
        listed = tr.step(both)
    assert listed.observation.intruder_mask.sum(axis=1).tolist() == [1, 0]
    tr.reset(1)
    assert tr.step(empty).observation.intruder_mask.sum() == 0 and not tr.tracks().alive.any()


def test_planes_pass_through_as_listed():
    ground = [GROUND, 0.0, 0.0, -3.0, -2.0, 0.0, 0.0, 2.0, 0.0, 0.0, 20.0, 0.0, 0.0]
    obs = from_lists([np.array([ground])], np.array([[2.0, 0, 0]]), np.array([[20.0, 0, 0]]))
    listed = Tracker(dt=DT).step(obs)
    np.testing.assert_array_equal(listed.observation.events, obs.events)
    assert listed.track.tolist() == [[-1]]


def _ground_flight(altitudes, ego_vz):
    """Observations of an ego at ``altitudes`` climbing at ``ego_vz``: the ground listed below 5 m only."""
    out = []
    for z in altitudes:
        ego = np.array([[2.0, 0.0, ego_vz]])
        rows = [[GROUND, 0.0, 0.0, -z, -2.0, 0.0, -ego_vz, 2.0, 0.0, ego_vz, 20.0, 0.0, -z]] if z < 5.0 else []
        out.append(from_lists([np.array(rows).reshape(-1, 13)], ego, np.array([[20.0, 0.0, -z]])))
    return out


def test_the_ground_is_listed_where_it_was_last_seen_once_the_ego_climbs_out_of_range():
    """Climbing at 2 m/s from 3 m: above 5 m the event list drops the ground; the tracker keeps it,
    dead-reckoned, where the raw list's forecast would put it only 5 m below."""
    altitudes = 3.0 + 2.0 * DT * np.arange(1, 120)  # the world moves the ego by its new velocity
    tr = Tracker(dt=DT)
    for z, obs in zip(altitudes, _ground_flight(altitudes, 2.0)):
        out = tr.step(obs).observation
    ground = out.events[0][out.mask[0] & (out.events[0, :, 0] == GROUND)]
    assert altitudes[-1] > 14 and len(ground) == 1
    assert ground[0, 3] == pytest.approx(-altitudes[-1], abs=1e-9)


def test_a_ground_never_seen_is_out_of_reach_and_the_list_alone_is_kept_when_asked():
    obs = _ground_flight([12.0], 0.0)[0]
    out = Tracker(dt=DT).step(obs).observation
    assert out.events[0, out.mask[0], 3].tolist() == [-tracker_module.UNSEEN_GROUND]
    assert Tracker(TrackerConfig(remember_ground=False), dt=DT).step(obs).observation.mask.sum() == 0


def test_bad_settings_are_refused_by_name():
    for field, value in [("gate", -1.0), ("max_tracks", 0), ("coast_steps", -1), ("latency", 1.5),
                         ("position_noise", float("nan")), ("velocity_noise", 0.0)]:
        with pytest.raises(ConfigError, match=field):
            TrackerConfig(**{field: value})


def test_the_tracker_reads_no_truth():
    """It imports nothing of the simulator's state (nor do its kernels): it sees the observations it is given."""
    imported = set()
    for module in (tracker_module, tracker_module.kernels):
        tree = ast.parse(Path(module.__file__).read_text())
        imported |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not {m for m in imported if m and m.startswith(("era.world.sim", "era.world.state", "era.world.spawners",
                                                           "era.world.perception"))}


# -- the Kalman part against FilterPy, on recorded sequences of each kind of intruder ------------------------------

def _measurements(kind: str, steps: int = 80, seed: int = 0):
    """Noisy position and velocity measurements of one body (absolute, the ego at rest), None where dropped."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * DT
    if kind == "straight":
        pos = np.stack([3 - 1.5 * t, 0.5 + 0.2 * t, 1 + 0 * t], 1)
    elif kind == "swaying":  # a bird: base velocity plus a 0.6 m, 0.8 Hz sway across it
        w = 2 * np.pi * 0.8
        pos = np.stack([4 - 2 * t, 0.6 * np.sin(w * t), 1.5 + 0 * t], 1)
    elif kind == "turning":  # a coordinated turn at 0.5 rad/s, 3 m/s
        pos = np.stack([3 * np.sin(0.5 * t) / 0.5, 3 * (1 - np.cos(0.5 * t)) / 0.5, 1 + 0 * t], 1)
    else:  # pursuing: heading for the ego at the origin, 2 m/s
        pos = np.empty((steps, 3))
        pos[0] = [4.0, 2.0, 1.0]
        for i in range(1, steps):
            pos[i] = pos[i - 1] - 2.0 * DT * pos[i - 1] / np.linalg.norm(pos[i - 1])
    vel = np.gradient(pos, DT, axis=0)
    z_pos = pos + rng.normal(scale=0.05, size=pos.shape)
    z_vel = vel + rng.normal(scale=0.1, size=vel.shape)
    dropped = rng.random(steps) < 0.2
    dropped[:2] = False  # confirmed before the first drop
    return z_pos, z_vel, dropped


@pytest.mark.parametrize("kind", ["straight", "swaying", "turning", "pursuing"])
def test_the_kalman_estimates_are_filterpys(kind):
    from filterpy.kalman import KalmanFilter

    cfg = TrackerConfig(position_noise=0.05, velocity_noise=0.1, gate=5.0, coast_steps=100)
    z_pos, z_vel, dropped = _measurements(kind)
    tr = Tracker(cfg, dt=DT)
    q = cfg.acceleration_noise ** 2
    filters = []
    for axis in range(3):
        kf = KalmanFilter(dim_x=2, dim_z=2)
        kf.F = np.array([[1.0, DT], [0.0, 1.0]])
        kf.H = np.eye(2)
        kf.R = np.diag([cfg.position_noise ** 2, cfg.velocity_noise ** 2])
        kf.Q = q * np.array([[DT ** 4 / 4, DT ** 3 / 2], [DT ** 3 / 2, DT ** 2]])
        kf.x = np.array([[z_pos[0, axis]], [z_vel[0, axis]]])
        kf.P = kf.R.copy()
        filters.append(kf)
    for i in range(len(z_pos)):
        rows = [] if dropped[i] else [[DRONE, *z_pos[i], *z_vel[i], 0, 0, 0, 20, 0, 0]]
        tr.step(from_lists([np.array(rows).reshape(-1, 13)], np.zeros((1, 3)), np.array([[20.0, 0, 0]])))
        if i:
            for axis, kf in enumerate(filters):
                kf.predict()
                if not dropped[i]:
                    kf.update(np.array([z_pos[i, axis], z_vel[i, axis]]))
        state = tr.tracks()
        slot = int(np.flatnonzero(state.alive[0])[0])
        ours = np.stack([state.position[0, slot], state.velocity[0, slot]])
        theirs = np.array([[kf.x[0, 0] for kf in filters], [kf.x[1, 0] for kf in filters]])
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9, err_msg=f"step {i}")
        np.testing.assert_allclose(state.covariance[0, slot], filters[0].P, rtol=0, atol=1e-12)
