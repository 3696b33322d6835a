"""The dilemma family: symmetric encounters whose average escape is a collision."""

import numpy as np
import pytest

from era.config import ConfigError
from era.eval.config import BenchConfig
from era.eval.protocol import run_benchmark
from era.world.actions import nominal_velocity
from era.world.config import NominalConfig, WorldConfig
from era.world.sim import World
from era.world.spawners.common import CompositeSpawner
from era.world.spawners.config import ForkConfig
from era.world.spawners.forks import CROSSING_PAIR, FORK_BLOCKS, FORK_MODE_BASE, HEAD_ON, HEAD_ON_PAIR, WALL, ForkSpawner
from era.world.spawners.registry import BLOCKS as BLOCK_FAMILIES
from era.world.spawners.registry import make_spawner as block_spawner


def _one_kind(kind: int, **kw) -> ForkConfig:
    probs = [0.0] * 4
    probs[kind] = 1.0
    return ForkConfig(kind_probs=tuple(probs), **kw)


def _spawned(kind: int, B: int = 64, seed: int = 0):
    world = World(WorldConfig(), B, ForkSpawner(_one_kind(kind, first_delay=0.0)))
    world.reset(np.random.default_rng(seed))
    return world


@pytest.mark.parametrize("kind", [WALL, HEAD_ON, HEAD_ON_PAIR, CROSSING_PAIR])
def test_encounters_are_mirror_symmetric_about_the_nominal_path(kind):
    world = _spawned(kind)
    s = world.state
    assert s.active.any(axis=1).all() and s.pinned[s.active].all()
    assert (s.intr_mode[s.active] == FORK_MODE_BASE + kind).all()
    f = (s.goal - s.ego_pos) / np.linalg.norm(s.goal - s.ego_pos, axis=1, keepdims=True)
    left = np.cross([0.0, 0.0, 1.0], f)
    left /= np.linalg.norm(left, axis=1, keepdims=True)
    for b in range(world.batch_size):
        rel = s.intr_pos[b, s.active[b]] - s.ego_pos[b]
        vel = s.intr_vel[b, s.active[b]]
        # mirror about the vertical plane through the path: flip the lateral component
        mirror = lambda x: x - 2.0 * (x @ left[b])[:, None] * left[b]  # noqa: E731
        for pts, mir in ((rel, mirror(rel)), (vel, mirror(vel))):
            d = np.linalg.norm(pts[:, None, :] - mir[None, :, :], axis=-1)
            assert d.min(axis=1).max() < 1e-9


@pytest.mark.parametrize("kind", [WALL, HEAD_ON, HEAD_ON_PAIR, CROSSING_PAIR])
def test_flying_the_average_escape_straight_on_collides(kind):
    """With no avoidance (the mean of the mirrored escapes), the ego meets every encounter."""
    world = _spawned(kind, B=32, seed=1)
    hit = np.zeros(world.batch_size, bool)
    nominal = NominalConfig()
    for _ in range(100):  # 5 s: past the longest time to collision
        s = world.state
        out = world.step(nominal_velocity(s.goal - s.ego_pos, nominal))
        hit |= out.intruder_surface_distance < 0
    assert hit.all()


def test_wall_openings_are_passable_and_the_wall_is_not():
    cfg = _one_kind(WALL, first_delay=0.0)
    world = World(WorldConfig(), 16, ForkSpawner(cfg))
    world.reset(np.random.default_rng(2))
    s, r, r_ego = world.state, WorldConfig().intruder_radius[2], WorldConfig().ego_radius
    f = (s.goal - s.ego_pos) / np.linalg.norm(s.goal - s.ego_pos, axis=1, keepdims=True)
    left = np.cross([0.0, 0.0, 1.0], f)
    left /= np.linalg.norm(left, axis=1, keepdims=True)
    for b in range(16):
        lat = np.sort((s.intr_pos[b, s.active[b]] - s.ego_pos[b]) @ left[b])
        gaps = np.diff(lat) - 2 * r
        assert len(lat) == 2 * cfg.wall_centre + 1 + 2 * cfg.wall_outer
        wide = gaps > 2 * r_ego
        assert wide.sum() == 2  # exactly two openings, mirror images
        assert np.allclose(*gaps[wide]) and cfg.opening[0] <= gaps[wide][0] <= cfg.opening[1]


def test_bodies_stay_above_the_ground_and_in_capacity():
    world = World(WorldConfig(start=(0.0, 0.0, 0.6)), 64, block_spawner("fork-dense"))
    world.reset(np.random.default_rng(3), goal=np.array([50.0, 0.0, 0.6]))
    nominal = NominalConfig()
    for _ in range(300):
        s = world.state
        world.step(nominal_velocity(s.goal - s.ego_pos, nominal))
        lo, _ = world.altitude_band(s.intr_type)
        assert (s.intr_pos[..., 2][s.active] >= lo[s.active] - 1e-9).all()
        assert not (s.pinned & ~s.active).any()  # the fork spawner unpins what it removes


def test_fork_dense_adds_the_background_curriculum():
    sp = block_spawner("fork-dense")
    assert isinstance(sp, CompositeSpawner) and isinstance(sp.spawners[0], ForkSpawner)
    assert set(FORK_BLOCKS) <= set(BLOCK_FAMILIES)


def test_fork_is_seeded():
    a, b = _spawned(WALL, seed=5).state, _spawned(WALL, seed=5).state
    assert np.array_equal(a.intr_pos, b.intr_pos)
    assert not np.array_equal(a.intr_pos, _spawned(WALL, seed=6).state.intr_pos)


def test_config_names_the_field():
    with pytest.raises(ConfigError, match="background"):
        ForkConfig(background="nope")
    with pytest.raises(ConfigError, match="kind_probs"):
        ForkConfig(kind_probs=(1.0, 1.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="blocks"):
        BenchConfig(blocks=("forks",))


def test_fork_blocks_run_in_the_benchmark():
    cfg = BenchConfig(blocks=FORK_BLOCKS, episodes=1, max_steps=200, workers=1, bootstrap_resamples=0)
    rows = run_benchmark(["vpf"], cfg, progress=False).rows
    assert [r["block"] for r in rows] == list(FORK_BLOCKS)
    assert all(r["engaged_steps"] > 0 for r in rows)
