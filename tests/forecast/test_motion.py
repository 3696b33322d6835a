"""Motion models fitted from each track's own history: a swaying bird, a turning drone, a pursuer, a straight one."""

import numpy as np
import pytest

from era.codes import BIRD, DRONE, STATIC
from era.errors import ConfigError
from era.forecast.config import MotionConfig
from era.forecast.motion import CV, GROWTH, MODEL, OMEGA, PURSUIT, SWAY, TURN, TURN_RATE, MotionModels, body_positions
from era.forecast.tracker import Tracker
from era.world.events import from_lists
from era.world.state import pursue

pytestmark = pytest.mark.every_dispatch  # run again under another CPU's dispatch (tests/test_portability.py)

DT = 0.05
EGO_VEL = np.array([2.0, 0.0, 0.0])
HORIZON = np.arange(1, 31) * DT  # the forecast's 1.5 s, every step


def sway(t, base=(-1.5, 0.0, 0.0), amp=0.5, hz=0.6, phase=0.3, lat=(0.0, 1.0, 0.0)):
    """A bird as the world flies one: a base velocity plus ``amp·sin(2π·hz·t + phase)`` along ``lat``."""
    w = 2 * np.pi * hz
    pos = np.asarray(base) * t + amp * (np.sin(w * t + phase) - np.sin(phase)) * np.asarray(lat)
    return np.array([4.0, -1.0, 0.5]) + pos, np.asarray(base) + amp * w * np.cos(w * t + phase) * np.asarray(lat)


def turn(t, speed=2.5, rate=0.6, heading=np.pi):
    """A drone in a coordinated turn at ``rate`` rad/s and constant speed, stepped as the world steps it
    (move at the step's velocity, then turn it by ``rate·dt``)."""
    k = int(round(t / DT))
    psi = heading + rate * DT * np.arange(k + 1)
    vel = speed * np.stack([np.cos(psi), np.sin(psi), np.zeros(k + 1)], axis=1)
    return np.array([5.0, 1.0, 0.0]) + DT * vel[:k].sum(axis=0), vel[k]


def pursuer(rate=0.6, speed=2.5, start=(8.0, 4.0, 0.5), heading=(-1.0, -2.0, 0.0), steps=200):
    """A drone chasing the ego as the world flies one (move, then turn toward the ego by at most
    ``rate·dt``: :func:`era.world.state.pursue`); returns its ``t -> (position, velocity)``."""
    p, v = np.array(start), speed * np.array(heading) / np.linalg.norm(heading)
    path = [(p, v)]
    for k in range(1, steps):
        p = p + v * DT
        v = pursue(np.array(rate * DT), np.array(speed), v, p, EGO_VEL * k * DT)
        path.append((p, v))
    return lambda t: path[int(round(t / DT))]


def straight(t, vel=(-1.0, 0.5, 0.0)):
    return np.array([4.0, 2.0, 0.0]) + np.asarray(vel) * t, np.asarray(vel, float)


def fly(bodies, steps, seen=lambda k: True, config=None):
    """Track ``bodies`` ((kind, motion)) from their event lists for ``steps``; returns the tracker and models."""
    tracker, models = Tracker(dt=DT), MotionModels(config, dt=DT)
    for k in range(steps):
        t, ego = k * DT, EGO_VEL * k * DT
        rows = []
        for kind, motion in bodies:
            p, v = motion(t)
            if seen(k):
                rows.append([kind, *(p - ego), *(v - EGO_VEL), *EGO_VEL, 20.0, 0.0, 0.0])
        tracker.step(from_lists([np.array(rows).reshape(-1, 13)], EGO_VEL[None], np.array([[20.0, 0.0, 0.0]])))
        models.observe(tracker)
    return tracker, models


def forecast_error(tracker, models, slot, motion, steps):
    """Largest distance (m) over the horizon between the model's forecast and the body's true path."""
    tracks = tracker.tracks()
    now = (steps - 1) * DT
    path = body_positions(tracks.position[0, slot][None], tracks.velocity[0, slot][None],
                          models.params[0, slot][None], HORIZON, DT, EGO_VEL[None])[0]
    true = np.array([motion(now + h)[0] - EGO_VEL * (now) for h in HORIZON])
    return float(np.linalg.norm(path - true, axis=1).max())


def cv_error(tracker, slot, motion, steps):
    tracks = tracker.tracks()
    now = (steps - 1) * DT
    path = tracks.position[0, slot] + HORIZON[:, None] * tracks.velocity[0, slot]
    true = np.array([motion(now + h)[0] - EGO_VEL * now for h in HORIZON])
    return float(np.linalg.norm(path - true, axis=1).max())


def test_a_swaying_bird_is_fitted_and_forecast_within_centimetres_where_holding_its_velocity_misses_by_metres():
    tracker, models = fly([(BIRD, sway)], 60)
    p = models.params[0, 0]
    assert p[MODEL] == SWAY and p[OMEGA] == pytest.approx(2 * np.pi * 0.6, rel=0.03)
    assert forecast_error(tracker, models, 0, sway, 60) < 0.1
    assert cv_error(tracker, 0, sway, 60) > 0.5


def test_a_turning_drone_is_fitted_as_a_turn():
    tracker, models = fly([(DRONE, turn)], 40)
    p = models.params[0, 0]
    assert p[MODEL] == TURN and p[TURN_RATE] == pytest.approx(0.6, rel=0.02)
    assert forecast_error(tracker, models, 0, turn, 40) < 0.05 < cv_error(tracker, 0, turn, 40) / 10


def test_a_pursuer_tracking_the_ego_is_fitted_with_its_turn_rate_limit_and_forecast_within_centimetres():
    chase = pursuer()  # aligned with the ego after about 1 s, then only following its bearing
    tracker, models = fly([(DRONE, chase)], 30)
    p = models.params[0, 0]
    assert p[MODEL] == PURSUIT and p[TURN_RATE] == pytest.approx(0.6, rel=0.02)
    assert forecast_error(tracker, models, 0, chase, 30) < 0.05 < cv_error(tracker, 0, chase, 30) / 10


def test_a_bird_is_never_fitted_as_a_pursuer():
    tracker, models = fly([(BIRD, pursuer())], 30)
    assert models.params[0, 0, MODEL] != PURSUIT


def test_a_straight_drone_keeps_its_velocity_and_the_least_growth():
    tracker, models = fly([(DRONE, straight)], 40)
    p = models.params[0, 0]
    assert p[MODEL] == CV and p[GROWTH] == pytest.approx(MotionConfig().noise_floor)
    assert forecast_error(tracker, models, 0, straight, 40) < 1e-9


def test_a_young_track_holds_its_velocity_and_grows_its_radius():
    _, models = fly([(BIRD, sway)], 10)
    assert models.params[0, 0, MODEL] == CV and models.params[0, 0, GROWTH] == MotionConfig().young_growth


def test_a_static_body_never_moves_whatever_its_listing_says():
    _, models = fly([(STATIC, lambda t: (np.array([3.0, 0.0, 0.0]), np.zeros(3)))], 30)
    assert models.params[0, 0, MODEL] == CV and models.params[0, 0, GROWTH] == 0.0


def test_a_coasting_bird_keeps_its_sway_in_phase():
    steps = 60
    tracker, models = fly([(BIRD, sway)], steps, seen=lambda k: k < 55)  # the last five steps missed
    assert tracker.tracks().misses[0, 0] == 5 and models.params[0, 0, MODEL] == SWAY
    # the coasted position is the tracker's; the model's forecast from there keeps the sway's phase
    tracks = tracker.tracks()
    now = (steps - 1) * DT
    path = body_positions(tracks.position[0, :1], tracks.velocity[0, :1], models.params[0, :1], HORIZON, DT)[0]
    true = np.array([sway(now + h)[0] - EGO_VEL * now for h in HORIZON])
    drift = (path - path[0]) - (true - true[0])
    assert np.linalg.norm(drift, axis=1).max() < 0.1


def test_a_model_left_out_of_the_config_is_never_chosen():
    _, models = fly([(BIRD, sway)], 60, config=MotionConfig(models=("cv", "turn")))
    assert models.params[0, 0, MODEL] != SWAY


@pytest.mark.parametrize("field, value", [("models", ("sway",)), ("models", ("cv", "spin")), ("holdout", 0),
                                          ("history", 10), ("improvement", 0.0), ("sway_hz", (1.0, 0.5)),
                                          ("noise_floor", -1.0)])
def test_a_bad_motion_config_names_its_field(field, value):
    with pytest.raises(ConfigError, match=field):
        MotionConfig(**{field: value})


def test_a_believed_pursuer_is_described_with_its_rate_and_explained():
    """What a trace keeps of a pursuer (Belief.describe) and how `era explain` prints it."""
    from era.eval.explain import format_step
    from era.forecast.world_model import WorldModel

    chase, model = pursuer(), WorldModel(dt=DT)
    model.reset(1)
    for k in range(30):
        p, v = chase(k * DT)
        row = [DRONE, *(p - EGO_VEL * k * DT), *(v - EGO_VEL), *EGO_VEL, 20.0, 0.0, 0.0]
        belief = model.step(from_lists([np.array([row])], EGO_VEL[None], np.array([[20.0, 0.0, 0.0]])))
    (body,) = belief.describe(0, DT)
    assert body["model"] == "pursuit" and body["pursuit_rate_deg"] == pytest.approx(np.degrees(0.6), rel=0.02)
    assert body["speed"] == pytest.approx(2.5, rel=0.01)
    item = {"step": 29, "outcome": "clear", "min_surface_distance": 3.0, "events": [],
            "trace": {"world_model": [body], "engaged": False}}
    assert "pursuit at most 34." in format_step(item) and "deg/s toward the ego" in format_step(item)
