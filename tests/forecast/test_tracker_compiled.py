"""The compiled tracker (``Tracker.step``) is its NumPy definition (``Tracker.step_numpy``) bit for bit: the same
filtered lists and the same state after every step, on recorded flights and on long random sequences built to
reach every rule (dropouts, phantoms, duplicated detections, slots running out, planes coming and going)."""

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

import era.forecast.tracker as tracker_module
from era.codes import BIRD, CEILING, DRONE, GROUND, STATIC
from era.controllers.registry import make_controller
from era.errors import InputError
from era.eval.config import BenchConfig
from era.eval.protocol import make_episode
from era.forecast.config import TrackerConfig
from era.forecast.tracker import Tracker
from era.forecast.tracker_kernels import assignment
from era.world.config import PERCEPTION_PRESETS
from era.world.events import Observation, from_lists
from era.world.rollout import run_episode

pytestmark = pytest.mark.every_dispatch  # run again under another CPU's dispatch (tests/test_portability.py)

DT = 0.05
STATE = ("alive", "kind", "position", "velocity", "cov", "hits", "misses", "age", "ground", "ego")


def _same_steps(config, sequence, monkeypatch):
    """Step a NumPy and a compiled tracker through ``sequence``, asserting equal lists and states after
    every step; returns what the sequence reached: ambiguous rows, tied ones, untracked and coasting rows."""
    reached = {"ambiguous": 0, "tied": 0, "untracked": 0, "coasting": 0}
    gated_pairs = tracker_module.gated_pairs

    def counted(cost, allowed):
        per_track, per_det = allowed.sum(axis=2), allowed.sum(axis=1)
        for b in np.flatnonzero((per_track > 1).any(axis=1) | (per_det > 1).any(axis=1)):
            reached["ambiguous"] += 1
            sub = np.where(allowed[b], cost[b], np.inf)[per_track[b] > 0][:, per_det[b] > 0]
            reached["tied"] += len(np.unique(sub[np.isfinite(sub)])) < np.isfinite(sub).sum()
        return gated_pairs(cost, allowed)

    monkeypatch.setattr(tracker_module, "gated_pairs", counted)
    numpy, compiled = Tracker(config, DT), Tracker(config, DT)
    for i, obs in enumerate(sequence):
        want, got = numpy.step_numpy(obs), compiled.step(obs)
        pairs = [(f"observation.{n}", getattr(want.observation, n), getattr(got.observation, n))
                 for n in ("events", "mask", "ego_velocity", "goal_delta")]
        pairs += [(n, getattr(want, n), getattr(got, n)) for n in ("uncertainty", "track", "coasting")]
        pairs += [(n, getattr(numpy, n), getattr(compiled, n)) for n in STATE]
        for name, a, b in pairs:
            assert a.dtype == b.dtype and a.shape == b.shape, (i, name)
            np.testing.assert_array_equal(b, a, err_msg=f"step {i}: {name}")
        body = want.observation.intruder_mask
        reached["untracked"] += int((body & (want.track < 0)).sum())
        reached["coasting"] += int(want.coasting.sum())
    return reached


# -- recorded flights: the planner flying the extreme block through each perception preset ------------------------

@pytest.fixture(scope="module")
def flights():
    """Observations of a planner flight per perception preset (a few hundred steps each)."""
    out = {}
    for perception, steps in (("clean", 240), ("noisy", 200), ("degraded", 160)):
        world, seed, kw = make_episode(BenchConfig(seed=8191, episodes=4, perception=perception), "extreme", 0)
        kw["max_steps"] = steps
        out[perception] = run_episode(world, make_controller("planner"), seed, keep_observations=True, **kw).observations
    return out


@pytest.mark.parametrize("perception", ["clean", "noisy", "degraded"])
@pytest.mark.parametrize("max_tracks", [32, 3])
def test_the_compiled_step_is_the_numpy_step_on_recorded_flights(flights, perception, max_tracks, monkeypatch):
    config = TrackerConfig.for_sensor(PERCEPTION_PRESETS[perception], max_tracks=max_tracks)
    reached = _same_steps(config, flights[perception], monkeypatch)
    assert reached["ambiguous"] > 0 and reached["coasting"] > 0
    assert max_tracks == 32 or reached["untracked"] > 0  # three slots run out in traffic


def test_the_compiled_step_is_the_numpy_step_on_a_batch_of_flights_of_different_lengths(flights, monkeypatch):
    """Three flights side by side; each row's list is its own length, and a finished flight's row is empty."""
    rows = list(flights.values())
    batch = []
    for t in range(max(map(len, rows))):
        lists = [f[t].events[0][f[t].mask[0]] if t < len(f) else np.zeros((0, 13)) for f in rows]
        ego = np.stack([f[min(t, len(f) - 1)].ego_velocity[0] for f in rows])
        goal = np.stack([f[min(t, len(f) - 1)].goal_delta[0] for f in rows])
        batch.append(from_lists(lists, ego, goal))
    reached = _same_steps(TrackerConfig.for_sensor(PERCEPTION_PRESETS["noisy"], max_tracks=8), batch, monkeypatch)
    assert reached["ambiguous"] > 0 and reached["coasting"] > 0


# -- long random sequences ---------------------------------------------------------------------------------------

def _random_sequence(seed, steps=300, batch=4):
    """Lists of ``batch`` rows: bodies of every type crossing a small box around the ego (respawned as they
    leave it), each dropped at random, noisy, sometimes duplicated exactly (a tie), phantoms, the ground
    listed below 5 m and a ceiling above, while the ego climbs and sinks."""
    rng = np.random.default_rng(seed)
    n = rng.integers(2, 10, batch)
    kinds = [rng.choice([DRONE, BIRD, STATIC], k) for k in n]
    pos = [rng.uniform(-3, 3, (k, 3)) for k in n]
    vel = [np.where(kd[:, None] == STATIC, 0.0, rng.uniform(-2, 2, (k, 3))) for kd, k in zip(kinds, n)]
    ego = np.zeros((batch, 3))
    ego[:, 2] = rng.uniform(2, 8, batch)
    goal = rng.uniform(-20, 20, (batch, 3))
    out = []
    for t in range(steps):
        v_ego = np.stack([2 * np.cos(0.05 * t + np.arange(batch)), np.sin(0.03 * t) * np.ones(batch),
                          1.5 * np.sin(0.02 * t + np.arange(batch))], axis=1)
        ego += v_ego * DT
        lists = []
        for b in range(batch):
            pos[b] += vel[b] * DT
            gone = np.abs(pos[b] - ego[b]).max(axis=1) > 4
            pos[b][gone] = ego[b] + rng.uniform(-3, 3, (gone.sum(), 3))
            rows = []
            for i in np.flatnonzero(rng.random(n[b]) > 0.15):
                rel = pos[b][i] - ego[b] + rng.normal(0, 0.05, 3)
                rows.append([kinds[b][i], *rel, *(vel[b][i] + rng.normal(0, 0.1, 3) - v_ego[b]), *v_ego[b], *goal[b]])
                if rng.random() < 0.1:
                    rows.append(list(rows[-1]))
            for _ in range(rng.poisson(0.3)):
                rows.append([rng.choice([DRONE, BIRD]), *rng.uniform(-4, 4, 3), *rng.normal(0, 2, 3), *v_ego[b], *goal[b]])
            z = ego[b, 2]
            if z < 5:
                rows.append([GROUND, 0, 0, -z, *(-v_ego[b]), *v_ego[b], *goal[b]])
            if 9.0 - z < 5:
                rows.append([CEILING, 0, 0, 9.0 - z, *(-v_ego[b]), *v_ego[b], *goal[b]])
            lists.append(np.array(rows).reshape(-1, 13)[rng.permutation(len(rows))])
        out.append(from_lists(lists, v_ego, goal - ego))
    return out


@pytest.mark.parametrize("seed, config", [
    (0, TrackerConfig()),
    (1, TrackerConfig(max_tracks=3, confirm_hits=3, coast_steps=4, latency=2, position_noise_per_m=0.02,
                      velocity_noise_per_m=0.05)),
    (2, TrackerConfig(gate=1.5, gate_sigmas=5.0, coast_steps=40, remember_ground=False, position_noise=0.05)),
], ids=["default", "few-slots-latency", "wide-gate"])
def test_the_compiled_step_is_the_numpy_step_on_long_random_sequences(seed, config, monkeypatch):
    reached = _same_steps(config, _random_sequence(seed), monkeypatch)
    assert reached["ambiguous"] > 20 and reached["tied"] > 0 and reached["coasting"] > 0
    assert config.max_tracks > 3 or reached["untracked"] > 0


def test_the_assignment_is_scipys_ties_included():
    """Square, wide and tall costs, on integers and on a 0.1 grid (sums that tie, or nearly)."""
    rng = np.random.default_rng(0)
    for trial in range(3000):
        n, m = rng.integers(1, 10, 2)
        cost = rng.integers(0, 3, (n, m)).astype(float) if trial % 2 else np.round(rng.random((n, m)), 1) + 0.1
        rows, cols = linear_sum_assignment(cost)
        if n <= m:
            got = assignment(cost)
            np.testing.assert_array_equal(got, cols, err_msg=str(cost))
        else:  # the tracker assigns a tall matrix transposed, as scipy does
            got = assignment(np.ascontiguousarray(cost.T))
            assert sorted(zip(got.tolist(), range(m))) == sorted(zip(rows.tolist(), cols.tolist())), cost


def test_a_list_out_of_bounds_is_refused_as_make_observation_refuses_it():
    """Unvalidated input the filtered list would carry out of bounds raises the same InputError as the definition."""
    events = np.array([[[STATIC, 2e6, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0, 0]]])
    obs = Observation(events, np.ones((1, 1), bool), np.zeros((1, 3)), np.zeros((1, 3)))
    with pytest.raises(InputError, match="exceeds") as want:
        Tracker(TrackerConfig(max_tracks=1)).step_numpy(obs)
    with pytest.raises(InputError, match="exceeds") as got:
        Tracker(TrackerConfig(max_tracks=1)).step(obs)
    assert str(got.value) == str(want.value)
