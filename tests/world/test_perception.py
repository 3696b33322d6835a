"""Imperfect perception: a seeded transform of what controllers see; the truth judges outcomes."""

import numpy as np
import pytest

from era.config import ConfigError
from era.controllers.registry import make_controller
from era.eval.config import BenchConfig
from era.eval.protocol import run_benchmark
from era.world.config import PERCEPTION_PRESETS, PerceptionConfig, WorldConfig
from era.world.events import observe
from era.world.perception import Perception, make_perception
from era.world.rollout import run_episode
from era.world.sim import World
from era.world.spawners.config import CurriculumConfig
from era.world.spawners.curriculum import CurriculumSpawner


def _world(B: int = 8, seed: int = 0) -> World:
    world = World(WorldConfig(), B, CurriculumSpawner(CurriculumConfig(profile="extreme")))
    world.reset(np.random.default_rng(seed))
    for _ in range(10):
        world.step(np.tile([3.0, 1.0, 0.3], (B, 1)))
    return world


def test_clean_is_the_identity():
    assert make_perception("clean") is None and make_perception(PerceptionConfig()) is None
    assert PERCEPTION_PRESETS["clean"].clean and not PERCEPTION_PRESETS["degraded"].clean


def test_noise_grows_with_range():
    world = _world(B=64)
    p = Perception(PerceptionConfig(position_noise=0.1, position_noise_per_m=0.2))
    p.reset(0)
    s = world.state
    errs, rngs = [], []
    for _ in range(20):
        ps = p.perceive(s)
        M = s.active.shape[1]
        err = np.linalg.norm(ps.intr_pos[:, :M] - s.intr_pos, axis=-1)[s.active]
        errs.append(err)
        rngs.append(np.linalg.norm(s.intr_pos - s.ego_pos[:, None], axis=-1)[s.active])
    err, rng_m = np.concatenate(errs), np.concatenate(rngs)
    near, far = rng_m < np.median(rng_m), rng_m >= np.median(rng_m)
    assert err[far].mean() > 2 * err[near].mean()
    # per-axis std is a + b·d: the normalised error has the chi(3) mean sqrt(8/pi)
    assert abs((err / (0.1 + 0.2 * rng_m)).mean() - np.sqrt(8 / np.pi)) < 0.05


def test_dropout_false_positives_and_field_of_view():
    world = _world(B=256)
    s = world.state
    M = s.active.shape[1]
    p = Perception(PerceptionConfig(dropout=0.3))
    p.reset(1)
    seen = p.perceive(s).active[:, :M]
    assert not (seen & ~s.active).any()
    assert abs(seen.sum() / s.active.sum() - 0.7) < 0.05
    p = Perception(PerceptionConfig(false_positive=0.5, false_positive_range=4.0))
    p.reset(2)
    ps = p.perceive(s)
    assert abs(ps.active[:, M].mean() - 0.5) < 0.1
    assert (np.linalg.norm(ps.intr_pos[:, M] - s.ego_pos, axis=1) <= 4.0 + 1e-9).all()
    p = Perception(PerceptionConfig(fov_deg=90.0))
    p.reset(3)
    ps = p.perceive(s)
    heading = s.ego_vel / np.linalg.norm(s.ego_vel, axis=1, keepdims=True)
    rel = s.intr_pos - s.ego_pos[:, None]
    cos = np.einsum("bmk,bk->bm", rel, heading) / np.linalg.norm(rel, axis=-1)
    assert (ps.active[:, :M] == (s.active & (cos >= np.cos(np.pi / 4)))).all()


def test_latency_delays_detections_by_whole_steps():
    world = _world(B=4)
    p = Perception(PerceptionConfig(latency=2))
    p.reset(0)
    snaps = []
    for t in range(5):
        snaps.append(world.state.intr_pos.copy())
        ps = p.perceive(world.state)
        M = snaps[0].shape[1]
        assert np.array_equal(ps.intr_pos[:, :M], snaps[max(t - 2, 0)])
        assert np.array_equal(ps.ego_pos, world.state.ego_pos)  # the ego's own terms are current
        world.step(np.tile([3.0, 0.0, 0.0], (4, 1)))


def test_observe_accepts_the_perceived_state():
    world = _world(B=4)
    p = make_perception("degraded")
    p.reset(0)
    obs = observe(p.perceive(world.state))
    assert obs.events.shape[0] == 4 and np.isfinite(obs.events).all()


def test_seeded_per_episode_and_outcomes_on_the_truth():
    cfg = BenchConfig(blocks=("extreme",), episodes=1, max_steps=150, workers=1, bootstrap_resamples=0)
    from era.eval.protocol import make_episode

    def run(perception):
        world, seed, kw = make_episode(BenchConfig(**{**cfg.__dict__, "perception": perception}), "extreme", 0)
        return run_episode(world, make_controller("vpf"), seed, **kw)

    a, b, clean = run("degraded"), run("degraded"), run("clean")
    assert np.array_equal(a.commands, b.commands)
    assert not np.array_equal(a.commands, clean.commands)
    # a blind sensor: the controller sees nothing, yet engaged steps count the true intruders
    world, seed, kw = make_episode(cfg, "extreme", 0)
    kw["perception"] = Perception(PerceptionConfig(dropout=1.0))
    blind = run_episode(world, make_controller("vpf"), seed, keep_observations=True, **kw)
    assert not any(o.intruder_mask.any() for o in blind.observations)
    assert blind.n_events.sum() > 0 and blind.engaged.any()


def test_bench_perception_field_and_rows():
    with pytest.raises(ConfigError, match="perception"):
        BenchConfig(perception="foggy")
    with pytest.raises(ConfigError, match="dropout"):
        PerceptionConfig(dropout=1.5)
    with pytest.raises(ConfigError, match="latency"):
        PerceptionConfig(latency=-1)
    cfg = BenchConfig(blocks=("medium",), episodes=1, max_steps=100, workers=1, bootstrap_resamples=0,
                      perception="noisy")
    assert run_benchmark(["vpf"], cfg, progress=False).rows[0]["engaged_steps"] >= 0


def test_each_degraded_fault_alone_is_a_preset_clean_but_for_that_fault():
    from dataclasses import fields

    from era.world.config import DEGRADED_FAULTS

    degraded, clean = PERCEPTION_PRESETS["degraded"], PERCEPTION_PRESETS["clean"]
    for fault, names in DEGRADED_FAULTS.items():
        preset = PERCEPTION_PRESETS[f"degraded-{fault}"]
        for f in fields(PerceptionConfig):
            want = getattr(degraded if f.name in names else clean, f.name)
            assert getattr(preset, f.name) == want, (fault, f.name)
        assert not preset.clean
