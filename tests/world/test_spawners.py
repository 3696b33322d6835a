import numpy as np
import pytest

from era.errors import ConfigError
from era.world.config import WorldConfig
from era.world.sim import World
from era.world.spawners.config import CurriculumConfig, ExpertSpawnerConfig
from era.world.spawners.curriculum import COLLISION_COURSE, CROSSING, MULTI_CONFLICT, NEAR_MISS, CurriculumSpawner
from era.world.spawners.expert import ExpertSpawner


def test_expert_spawner_keeps_five_ahead_at_spawn_distance():
    world = World(WorldConfig(), 8, ExpertSpawner())
    world.reset(np.random.default_rng(3))
    s = world.state
    assert (s.active.sum(axis=1) == 5).all()
    rel = s.intr_pos - s.ego_pos[:, None]
    dist = np.linalg.norm(rel, axis=-1)[s.active]
    assert dist.min() >= 7.0 and dist.max() <= 12.0
    goal_dir = (s.goal - s.ego_pos) / np.linalg.norm(s.goal - s.ego_pos, axis=1, keepdims=True)
    along = np.einsum("bmk,bk->bm", rel, goal_dir)[s.active]
    assert along.min() > 0  # ahead of the ego
    # intercept-style: moving intruders head roughly toward the ego
    moving = s.active & (np.linalg.norm(s.intr_vel, axis=-1) > 0)
    closing = np.einsum("bmk,bmk->bm", -rel, s.intr_vel)[moving]
    assert (closing > 0).mean() > 0.9


def test_expert_spawner_respawns_passed_intruders():
    world = World(WorldConfig(), 1, ExpertSpawner(ExpertSpawnerConfig(speed=(0.0, 0.0))))
    world.reset(np.random.default_rng(0), start=[0, 0, 0], goal=[200, 0, 0])
    first = world.state.intr_pos[0, :5].copy()
    for _ in range(200):  # 10 s at 5 m/s: every initial intruder is passed
        world.step(np.array([[5.0, 0, 0]]))
    assert world.state.active[0].sum() == 5
    assert not np.any(np.all(np.isclose(world.state.intr_pos[0, :5][:, None], first[None]), axis=-1))


def closest_approach(world: World, steps: int):
    """Fly the ego at constant velocity with no respawns; per slot: time and surface distance of
    the closest approach, exact between samples (relative motion is linear within a step)."""
    world.spawner = None
    s = world.state
    v = s.ego_vel.copy()
    radii = world.config.ego_radius + s.intr_radius
    best = np.full(s.active.shape, np.inf)
    when = np.zeros(s.active.shape)
    r_prev = s.intr_pos - s.ego_pos[:, None]
    for t in range(steps):
        world.step(v)
        r_new = s.intr_pos - s.ego_pos[:, None]
        seg = r_new - r_prev
        frac = np.clip(-np.einsum("bmk,bmk->bm", r_prev, seg) / np.maximum(np.einsum("bmk,bmk->bm", seg, seg), 1e-12), 0, 1)
        d = np.linalg.norm(r_prev + frac[..., None] * seg, axis=-1) - radii
        better = s.active & (d < best)
        best = np.where(better, d, best)
        when = np.where(better, (t + frac) * world.config.dt, when)
        r_prev = r_new
    return when, best


@pytest.mark.parametrize("mode_index, mode", [(0, COLLISION_COURSE), (1, NEAR_MISS), (2, CROSSING), (3, MULTI_CONFLICT)])
@pytest.mark.parametrize("difficulty", [0.0, 0.5, 1.0])
def test_curriculum_encounters_have_the_claimed_ttc_and_clearance(mode_index, mode, difficulty):
    probs = [0.0] * 4
    probs[mode_index] = 1.0
    cfg = CurriculumConfig(profile="extreme", mode_probs=tuple(probs), type_probs=(1.0, 0.0, 0.0), jitter=0.0)
    spawner = CurriculumSpawner(cfg, difficulty=difficulty)
    world = World(WorldConfig(), 16, spawner)
    world.reset(np.random.default_rng(7), start=[0, 0, 1.5])
    world.state.ego_vel[:] = [3.0, 1.2, 0.1]  # a moving ego, so the geometry is not trivial
    world.despawn(world.state.active.copy())
    world.state.time[:] = 1.0  # past the spawn interval
    spawner.update(world, np.random.default_rng(8))
    s = world.state
    assert s.active.sum() >= 16  # one encounter per environment (2-3 intruders if multi)
    ttc, clearance = s.intr_ttc.copy(), s.intr_clearance.copy()
    modes = s.intr_mode.copy()
    active = s.active.copy()
    np.testing.assert_allclose(ttc[active], spawner.ttc)
    when, best = closest_approach(world, int(3.0 / world.config.dt))
    np.testing.assert_allclose(when[active], ttc[active], atol=1e-6)
    np.testing.assert_allclose(best[active], clearance[active], atol=1e-6)
    if mode in (NEAR_MISS, CROSSING):
        np.testing.assert_allclose(clearance[active], spawner.clearance)
    if mode == COLLISION_COURSE:
        assert np.all(best[active] < 0)
    if mode == MULTI_CONFLICT:
        assert set(np.unique(modes[active])) == {COLLISION_COURSE, NEAR_MISS}


def test_curriculum_difficulty_interpolates_ttc_and_clearance():
    lo, hi = CurriculumSpawner(difficulty=0.0), CurriculumSpawner(difficulty=1.0)
    assert (lo.ttc, lo.clearance) == (2.5, 3.0)
    assert (hi.ttc, hi.clearance) == pytest.approx((0.25, 0.3))
    assert CurriculumSpawner(difficulty=0.5).ttc == pytest.approx(1.375)


def test_curriculum_keeps_profile_density_with_speeds_in_range():
    for profile, target in (("easy", 6), ("medium", 10), ("hard", 16), ("extreme", 22)):
        world = World(WorldConfig(), 4, CurriculumSpawner(CurriculumConfig(profile=profile)))
        world.reset(np.random.default_rng(0))
        counts = []
        for _ in range(200):
            world.step(np.tile([3.0, 1.0, 0.3], (4, 1)))
            counts.append(world.state.active.sum(axis=1))
        counts = np.array(counts)
        assert counts.max() <= target
        assert np.median(counts[50:]) >= target - 2, profile  # persistent density
        s = world.state
        speed = np.linalg.norm(s.intr_base_vel, axis=-1)[s.active & (s.intr_type != 2)]
        assert speed.min() >= 5.0 - 1e-9 and speed.max() <= 8.0 + 1e-9


def test_curriculum_bad_values():
    with pytest.raises(ConfigError, match="difficulty"):
        CurriculumConfig(difficulty=1.5)
    with pytest.raises(ConfigError, match="profile"):
        CurriculumConfig(profile="insane")
    with pytest.raises(ConfigError, match="active"):
        CurriculumConfig(active=30)
    with pytest.raises(ConfigError, match="active"):
        World(WorldConfig(max_intruders=10), 1, CurriculumSpawner(CurriculumConfig(profile="extreme"))).reset(
            np.random.default_rng(0))


def test_static_obstacles_sit_on_the_path_with_the_claimed_clearance():
    cfg = CurriculumConfig(profile="extreme", mode_probs=(0.0, 1.0, 0.0, 0.0), type_probs=(0.0, 0.0, 1.0), jitter=0.0)
    spawner = CurriculumSpawner(cfg, difficulty=0.3)
    world = World(WorldConfig(), 8, spawner)
    world.reset(np.random.default_rng(1))
    world.state.ego_vel[:] = [3.0, 0.0, 0.0]
    world.despawn(world.state.active.copy())
    world.state.time[:] = 1.0
    spawner.update(world, np.random.default_rng(2))
    active = world.state.active.copy()
    ttc, clearance = world.state.intr_ttc.copy(), world.state.intr_clearance.copy()
    when, best = closest_approach(world, 80)
    np.testing.assert_allclose(when[active], ttc[active], atol=1e-6)
    np.testing.assert_allclose(best[active], clearance[active], atol=1e-6)
