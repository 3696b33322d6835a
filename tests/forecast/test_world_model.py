"""The world model's belief, and the forecast's kernel flying each row by its own motion model."""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from era.codes import BIRD, DRONE, GROUND
from era.errors import InputError
from era.forecast.config import FORECASTS, SearchConfig, WorldModelConfig, forecast_config
from era.forecast.kernels import forecast_events
from era.forecast.motion import GROWTH, PARAMS, RADIUS, body_positions
from era.forecast.predict import predict
from era.forecast.scene import scene_from_events
from era.forecast.search import direction_pattern, search_candidates
from era.forecast.world_model import WorldModel
from era.world.config import EventConfig, WorldConfig
from era.world.events import from_lists

pytestmark = pytest.mark.every_dispatch  # run again under another CPU's dispatch (tests/test_portability.py)

EGO_VEL = np.array([[2.0, 0.0, 0.0]])
GOAL = np.array([[20.0, 0.0, 0.0]])


def _observation(rng, n=6):
    """An event list of ``n`` drones and birds around a UAV 3 m up, and its ground event."""
    rows = []
    for _ in range(n):
        p = rng.uniform(-4, 4, 3)
        p[2] = rng.uniform(-1.5, 1.5)
        rows.append([rng.choice([DRONE, BIRD]), *p, *rng.uniform(-3, 3, 3), *EGO_VEL[0], *GOAL[0]])
    rows.append([GROUND, 0.0, 0.0, -3.0, *-EGO_VEL[0], *EGO_VEL[0], *GOAL[0]])
    return from_lists([np.array(rows)], EGO_VEL, GOAL)


def _motion(rng, obs):
    """Random models for every row: cv, sway, turn and pursuit, with uncertainty."""
    m = np.zeros((*obs.mask.shape, PARAMS))
    for j in range(obs.mask.shape[1]):
        kind = j % 4
        m[0, j, 0] = kind
        m[0, j, 1:10] = rng.uniform(-2, 2, 9)
        m[0, j, 10] = rng.uniform(2.0, 6.0) if kind == 1 else 0.0
        m[0, j, 11], m[0, j, 12] = (rng.uniform(-1, 1), rng.uniform(-1, 1)) if kind == 2 else (0.0, 0.0)
        m[0, j, 11] = rng.uniform(0.2, 1.5) if kind == 3 else m[0, j, 11]  # a pursuit's largest rate
        m[0, j, 13] = rng.uniform(0, 0.3) if kind in (1, 2) else 0.0  # since the last fit
        m[0, j, GROWTH], m[0, j, RADIUS] = rng.uniform(0, 0.5), rng.uniform(0, 0.3)
    return m


def test_each_row_flies_its_own_model_in_the_kernel_as_body_positions_defines_it():
    rng = np.random.default_rng(3)
    world, cfg = WorldConfig(), SearchConfig()
    for trial in range(8):
        obs = _observation(rng)
        motion = _motion(rng, obs)
        cmds = search_candidates(obs.goal_delta, obs.ego_velocity, cfg, direction_pattern(cfg), world.v_max)
        got = forecast_events(obs, np.arange(1), cmds, cmds[:, 0], cfg, world.v_max, motion=motion).min_clearance
        # the definition: the ego's path from predict, each body's from body_positions, held in its band
        scene = scene_from_events(obs, world, EventConfig())
        pred = predict(scene, cmds, cfg)
        body = scene.active[0]
        vel = scene.vel[0, body]
        q = body_positions(scene.rel_pos[0, body], vel, motion[0, body], pred.t, world.dt,
                           np.broadcast_to(scene.ego_vel[0], vel.shape))  # [n,K,3]
        q[..., 2] = np.clip(q[..., 2], (scene.z_min[0, body] - scene.ego_z[0])[:, None],
                            (scene.z_max[0, body] - scene.ego_z[0])[:, None])
        reach = (world.ego_radius + scene.radius[0, body][:, None] + motion[0, body, RADIUS][:, None]
                 + motion[0, body, GROWTH][:, None] * pred.t[None])  # [n,K]
        d = np.linalg.norm(q[:, :, None, :] - pred.ego[0][None], axis=-1) - reach[..., None]  # [n,K,C]
        d = np.minimum(d.min(axis=0), scene.ego_z[0] + pred.ego[0, ..., 2] - world.ego_radius)  # the ground
        # bodies that cannot come within the warning distance are left out (predict's rule): compare below it
        cap = world.ego_radius + world.warning_distance
        np.testing.assert_allclose(np.minimum(got[0], cap), np.minimum(d.min(axis=0) - cfg.margin, cap), atol=2e-5,
                                   err_msg=f"trial {trial}")


def test_rows_at_constant_velocity_with_no_uncertainty_are_the_raw_lists_forecast_bit_for_bit():
    rng = np.random.default_rng(5)
    obs, cfg = _observation(rng), SearchConfig()
    cmds = search_candidates(obs.goal_delta, obs.ego_velocity, cfg, direction_pattern(cfg), 5.0)
    raw = forecast_events(obs, np.arange(1), cmds, cmds[:, 0], cfg, 5.0)
    still = forecast_events(obs, np.arange(1), cmds, cmds[:, 0], cfg, 5.0, motion=np.zeros((*obs.mask.shape, PARAMS)))
    for field in dataclasses.fields(raw):
        np.testing.assert_array_equal(getattr(raw, field.name), getattr(still, field.name))


def test_a_motion_array_that_does_not_fit_the_list_is_refused():
    obs, cfg = _observation(np.random.default_rng(1)), SearchConfig()
    with pytest.raises(InputError, match="motion"):
        forecast_events(obs, np.arange(1), obs.ego_velocity[:, None], obs.ego_velocity, cfg,
                        motion=np.zeros((1, 2, PARAMS)))


def test_the_forecast_ladder_adds_one_thing_per_rung():
    assert forecast_config("cv") is None
    cfgs = [forecast_config(f) for f in FORECASTS[1:]]
    assert [c.tracks for c in cfgs] == [False, True, True, True, True]
    assert [c.motion is not None for c in cfgs] == [False, False, True, True, True]
    assert [c.uncertainty for c in cfgs] == [False, False, False, False, True]
    assert "turn" not in cfgs[2].motion.models and {"turn", "pursuit"} <= set(cfgs[3].motion.models)


def test_the_ground_rung_is_the_raw_list_with_the_ground_remembered_once_it_is_no_longer_listed():
    model = WorldModel(forecast_config("ground"))
    model.reset(1)
    rng = np.random.default_rng(2)
    listed = _observation(rng)
    belief = model.step(listed)
    assert belief.motion is None and belief.observation is listed  # the ground is listed: the raw list as it is
    unlisted = from_lists([listed.events[0, listed.mask[0] & (listed.events[0, :, 0] != GROUND)]], EGO_VEL, GOAL)
    belief = model.step(unlisted)
    rows = belief.observation.events[0, belief.observation.mask[0]]
    assert (rows[:, 0] == GROUND).sum() == 1 and len(rows) == unlisted.mask.sum() + 1
    np.testing.assert_allclose(rows[rows[:, 0] == GROUND, 3], -3.0)  # the ego flew level: the ground stayed 3 m below


def test_the_tracked_belief_carries_a_coasting_tracks_radius():
    model = WorldModel(WorldModelConfig())
    model.reset(1)
    bird = [BIRD, 3.0, 0.0, 0.0, -2.0, 0.0, 0.0, *EGO_VEL[0], *GOAL[0]]
    for _ in range(4):
        model.step(from_lists([np.array([bird])], EGO_VEL, GOAL))
    belief = model.step(from_lists([np.zeros((0, 13))], EGO_VEL, GOAL))  # missed
    row = np.flatnonzero(belief.tracked.coasting[0])
    assert len(row) == 1 and belief.motion[0, row[0], RADIUS] == pytest.approx(model.tracker.config.radius_growth)


def test_the_world_model_never_reads_the_worlds_truth():
    """Importing the forecast's belief (tracker, motion models, world model) loads no module of the world's state."""
    code = ("import sys, era.forecast.world_model; "
            "print(sorted(m for m in sys.modules if m in ('era.world.state', 'era.world.sim', 'era.world.env')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
