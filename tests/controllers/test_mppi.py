"""The ``mppi`` controller: pytorch-mppi on the planner's world model and cost, by example."""

import subprocess
import sys

import numpy as np
import pytest

from era.codes import BIRD, COLLISION, DRONE, GROUND, STATIC
from era.controllers.config import MPPIConfig, OracleConfig
from era.controllers.failsafe import Failsafe
from era.controllers.mppi import MPPIController
from era.controllers.registry import make_controller
from era.errors import ConfigError
from era.forecast.config import SearchConfig
from era.forecast.kernels import forecast_events
from era.forecast.motion import GROWTH, PARAMS, RADIUS
from era.forecast.search import direction_pattern, search_candidates
from era.world.config import WorldConfig
from era.world.events import from_lists
from era.world.rollout import run_episode
from era.world.sim import World
from utils import curriculum_observations, fixed

EGO_VEL, GOAL = np.array([[5.0, 0.0, 0.0]]), np.array([[30.0, 0.0, 0.0]])


def dead_ahead(distance: float):
    """The ego at 5 m/s, 10 m up (no ground listed), a static obstacle ``distance`` m straight ahead, its goal
    behind it."""
    row = [STATIC, distance, 0.0, 0.0, *-EGO_VEL[0], *EGO_VEL[0], *GOAL[0]]
    return from_lists([np.array([row])], EGO_VEL, GOAL)


def test_it_slows_toward_an_obstacle_dead_ahead_and_flies_around_it():
    mppi = make_controller("mppi")
    mppi.reset(seed=0)
    cmd = mppi.act(dead_ahead(1.5))  # 0.95 m of surface gap at 5 m/s: closer than it can brake
    assert cmd[0, 0] < 4.0 and np.linalg.norm(cmd) <= mppi.v_max + 1e-9
    # from rest, the obstacle 6 m ahead between it and the goal: never touched, left behind
    rec = run_episode(World(WorldConfig(), 1, None), make_controller("mppi"), 0, 80, start=np.array([0.0, 0.0, 10.0]),
                      goal=np.array([30.0, 0.0, 10.0]), fixed=fixed(([6.0, 0.0, 10.0], [0.0, 0.0, 0.0], STATIC)))
    assert not (rec.outcome == COLLISION).any() and rec.min_surface.min() > 0.0
    assert rec.positions[-1, 0] > 8.0


def test_the_same_seed_gives_the_same_commands_and_reset_clears_the_warm_start():
    scenes = curriculum_observations(batch=2, steps=8)
    mppi = make_controller("mppi")
    mppi.reset(seed=7, batch_size=2)
    first = [mppi.act(o) for o in scenes]
    mppi.reset(seed=7, batch_size=2)  # the sequence it had warmed up is gone: the episode starts again
    np.testing.assert_array_equal(np.stack([mppi.act(o) for o in scenes]), np.stack(first))
    mppi.reset(seed=8, batch_size=2)
    assert not np.array_equal(mppi.act(scenes[0]), first[0])


def test_a_rows_commands_do_not_depend_on_the_rows_batched_with_it():
    scenes = curriculum_observations(batch=3, steps=4)
    batched = make_controller("mppi")
    batched.reset(seed=2, batch_size=3)
    together = np.stack([batched.act(o) for o in scenes])
    alone = make_controller("mppi")
    alone.reset(seed=2, batch_size=1)
    row = [from_lists([o.events[1][o.mask[1]]], o.ego_velocity[1:2], o.goal_delta[1:2]) for o in scenes]
    np.testing.assert_allclose(np.stack([alone.act(o) for o in row])[:, 0], together[:, 1], atol=1e-9)


def test_a_held_command_costs_what_the_planner_scores_it():
    """MPPI weighs its samples by the planner's cost on the same belief: each row's own motion model (cv, sway,
    turn), its uncertainty, the altitude bands and the ground."""
    rng = np.random.default_rng(4)
    ego, goal = np.array([[2.0, 0.5, 0.0]]), np.array([[25.0, 5.0, 1.0]])
    r, a = rng.uniform(2.0, 8.0, 7), rng.uniform(-np.pi, np.pi, 7)  # 2 to 8 m away
    rows = [[[DRONE, BIRD, STATIC][j % 3], r[j] * np.cos(a[j]), r[j] * np.sin(a[j]), rng.uniform(-1.5, 1.5),
             *rng.uniform(-3, 3, 3), *ego[0], *goal[0]] for j in range(7)]
    rows.append([GROUND, 0.0, 0.0, -2.0, *-ego[0], *ego[0], *goal[0]])
    obs = from_lists([np.array(rows)], ego, goal)
    motion = np.zeros((*obs.mask.shape, PARAMS))
    for j in range(7):
        model = j % 3
        motion[0, j, 0] = model
        motion[0, j, 1:10] = rng.uniform(-2, 2, 9)
        motion[0, j, 10] = rng.uniform(2.0, 6.0) if model == 1 else 0.0
        motion[0, j, 11:13] = rng.uniform(-1, 1, 2) if model == 2 else 0.0
        motion[0, j, 13] = rng.uniform(0, 0.3) if model else 0.0
        motion[0, j, GROWTH], motion[0, j, RADIUS] = rng.uniform(0, 0.5), rng.uniform(0, 0.3)
    search = SearchConfig()
    cmds = search_candidates(obs.goal_delta, obs.ego_velocity, search, direction_pattern(search), 5.0)  # [1,C,3]
    planner = forecast_events(obs, np.arange(1), cmds, cmds[:, 0], search, 5.0, motion=motion)
    mppi = MPPIController()
    held = np.repeat(cmds[:, :, None, :], mppi.steps, axis=2)
    cost, clearance = mppi.evaluate(obs, held, motion)
    assert np.isfinite(planner.contact_time).any() and (planner.safety == 0).any()  # some collide, some fly clear
    np.testing.assert_allclose(cost, planner.cost, rtol=1e-5)
    near = planner.min_clearance < WorldConfig().ego_radius + WorldConfig().warning_distance  # the planner's reach
    np.testing.assert_allclose(clearance[near], planner.min_clearance[near], atol=1e-5)


def test_a_bad_setting_is_refused_naming_its_field():
    for field, value in (("num_samples", 0), ("horizon", 0.0), ("lambda_", -1.0), ("noise_sigma", float("nan")),
                         ("threads", 1.5), ("cost", OracleConfig())):
        with pytest.raises(ConfigError, match=f"config field '{field}'"):
            MPPIConfig(**{field: value})
    with pytest.raises(ConfigError, match="config field 'config'"):
        MPPIController(SearchConfig())


def test_finite_input_gives_finite_commands_within_v_max():
    mppi = make_controller("mppi", forecast="cv")
    for obs in curriculum_observations(batch=4, steps=6)[::2]:
        mppi.reset(seed=1, batch_size=4)
        assert np.isfinite(mppi.act(obs)).all()
    still = from_lists([np.zeros((0, 13)), np.zeros((0, 13))], np.array([[0.0, 0.0, 0.0], [-5.0, 0.0, 0.0]]),
                       np.zeros((2, 3)))  # nothing listed, at the goal, one flying away from it at v_max
    mppi.reset(seed=1, batch_size=2)
    cmd = mppi.act(still)
    assert np.isfinite(cmd).all() and (np.linalg.norm(cmd, axis=1) <= mppi.v_max + 1e-9).all()
    inside = dead_ahead(0.1)  # already overlapping the obstacle
    mppi.reset(seed=1)
    assert np.isfinite(mppi.act(inside)).all()


def test_the_failsafe_wraps_it_and_its_traces_say_what_it_weighed():
    import torch

    scenes = curriculum_observations(batch=3, steps=3)
    safe = Failsafe(make_controller("mppi"))
    safe.reset(seed=0, batch_size=3)
    threads = torch.get_num_threads()
    for obs in scenes[:-1]:
        safe.act(obs)
    cmd, traces = safe.act_with_trace(scenes[-1])
    assert torch.get_num_threads() == threads  # its one thread inside act, restored after
    assert cmd.shape == (3, 3) and len(traces) == 3
    for t in traces:
        assert t["controller"] == "mppi" and t["failsafe"] is None and t["samples"] == MPPIConfig().num_samples
        assert t["horizon_steps"] == 30 and isinstance(t["world_model"], list)
    assert safe.stats()["plans"] == 9


def test_building_the_registry_and_the_latency_table_imports_no_torch():
    code = ("import sys, era.controllers.registry, era.eval.perf.latency; "
            "print([m for m in ('torch', 'pytorch_mppi') if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stderr
