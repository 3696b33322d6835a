import json
import zipfile
from dataclasses import replace

import numpy as np
import pytest

from era.artifacts.io import save_arrays
from era.codes import COLLISION, SAFE, WARNING
from era.errors import ConfigError, DataFormatError
from era.eval.config import BenchConfig
from era.eval.protocol import make_episode, sample_goal
from era.seeding import derive_seed
from era.train import dataset
from era.train.config import DatasetConfig
from era.world.actions import nominal_velocity


@pytest.fixture(scope="module")
def small():
    return dataset.generate(DatasetConfig.paper(episodes=3, seed=4), workers=1, progress=False)


@pytest.fixture(scope="module")
def covering():
    """Two short curriculum episodes (medium, extreme) with every step kept."""
    cfg = DatasetConfig(episodes=2, max_steps=300, seed=3, spawner="curriculum", episode_rule="all")
    return dataset.generate(cfg, workers=1, progress=False)


def test_pairs_are_residuals_of_the_teacher(small):
    assert len(small) > 300 and small.episode_kept.all() and small.episode_reached.all()
    np.testing.assert_allclose(small.action, small.teacher_velocity - small.nominal_velocity)
    gd = small.goal - small.ego_position
    np.testing.assert_allclose(small.nominal_velocity, nominal_velocity(gd, small.config.vpf.nominal))
    empty = small.counts == 0
    assert empty.any() and (~empty).any()
    np.testing.assert_allclose(small.action[empty], 0.0, atol=1e-12)  # nothing in range: no avoidance
    obs = small.observations(np.arange(10))
    assert obs.events.shape[0] == 10 and obs.counts.tolist() == small.counts[:10].tolist()
    np.testing.assert_allclose(obs.events[0][obs.mask[0]], small.event_list(0))


def test_paper_mode_is_the_papers_expert_set():
    p = DatasetConfig.paper()
    assert (p.episodes, p.max_steps, p.spawner, p.teacher, p.episode_rule) == (50, 1000, "expert", "vpf",
                                                                               "reached-only")
    d = DatasetConfig()  # the default covers the benchmark: curriculum episodes up to its step limit
    assert d.spawner in ("mix", "curriculum") and d.max_steps == BenchConfig().max_steps
    assert set(d.profiles) == set(BenchConfig().blocks) and d.episode_rule == "all" and d.teacher == "vpf"


def test_same_seed_same_data(small):
    again = dataset.generate(DatasetConfig.paper(episodes=3, seed=4), workers=2, progress=False)
    np.testing.assert_array_equal(small.action, again.action)
    np.testing.assert_array_equal(small.events, again.events)


def test_round_trip(small, covering, tmp_path):
    for ds in (small, covering):
        path = tmp_path / "ds.npz"
        dataset.save(ds, path)
        back = dataset.load(path)
        assert back.config == ds.config and len(back) == len(ds)
        for name in ("events", "offsets", "action", "outcome", "episode", "step", "ego_position", "episode_reached",
                     "episode_spawner"):
            np.testing.assert_array_equal(getattr(back, name), getattr(ds, name))
    assert not list(tmp_path.glob(".*tmp"))  # no temporary left behind


def test_truncated_corrupted_foreign_and_versioned_files_are_refused(small, tmp_path):
    good = tmp_path / "ds.npz"
    dataset.save(small, good)
    raw = good.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DataFormatError, match="not a readable ERA file"):
        dataset.load(tmp_path / "cut.npz")
    # flip a byte inside the stored action array (uncompressed npz: find it by content)
    flipped = bytearray(raw)
    needle = small.action[5].tobytes()
    at = raw.find(needle)
    flipped[at] ^= 0xFF
    (tmp_path / "flip.npz").write_bytes(bytes(flipped))
    with pytest.raises(DataFormatError, match="content hash|not a readable"):
        dataset.load(tmp_path / "flip.npz")
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    with pytest.raises(DataFormatError, match="not an ERA file"):
        dataset.load(tmp_path / "foreign.npz")
    save_arrays(tmp_path / "v99.npz", dataset.KIND, 99, {"x": np.zeros(1)})
    with pytest.raises(DataFormatError, match="format version 99"):
        dataset.load(tmp_path / "v99.npz")
    save_arrays(tmp_path / "other.npz", "checkpoint", 1, {"x": np.zeros(1)})
    with pytest.raises(DataFormatError, match="not an ERA .*expected 'expert-dataset'"):
        dataset.load(tmp_path / "other.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(DataFormatError):
        dataset.load(tmp_path / "text.npz")
    with pytest.raises(DataFormatError, match="no such file"):
        dataset.load(tmp_path / "missing.npz")
    assert zipfile.is_zipfile(good) and json  # the good file is untouched
    dataset.load(good)


def test_older_data_sets_are_refused_saying_why(small, tmp_path):
    save_arrays(tmp_path / "v1.npz", dataset.KIND, 1, {"x": np.zeros(1)})  # a well-formed version-1 file
    with pytest.raises(DataFormatError, match="made without a ground.*regenerate it"):
        dataset.load(tmp_path / "v1.npz")
    save_arrays(tmp_path / "v2.npz", dataset.KIND, 2, {"x": np.zeros(1)})
    with pytest.raises(DataFormatError, match="version 2, made before .*outcome.*--mode paper"):
        dataset.load(tmp_path / "v2.npz")
    assert dataset.VERSION == 3
    # the data hold ground events: type 3, straight below the ego
    ground = small.events[small.events[:, 0] == 3]
    assert len(ground) and np.all(ground[:, 1:3] == 0) and np.all(ground[:, 3] < 0)
    np.testing.assert_allclose(ground[:, 4:7], -ground[:, 7:10])  # Δv = −v_ego


def test_episode_plan_of_each_spawner():
    mix = dataset.episode_plan(DatasetConfig(episodes=10, mix_expert_share=0.2))
    assert mix[:2] == [("expert", 0), ("expert", 1)]
    assert mix[2:] == [("medium", 0), ("extreme", 0), ("medium", 1), ("extreme", 1), ("medium", 2), ("extreme", 2),
                       ("medium", 3), ("extreme", 3)]
    assert dataset.episode_plan(DatasetConfig(episodes=3, spawner="expert")) == [("expert", j) for j in range(3)]
    assert [s for s, _ in dataset.episode_plan(DatasetConfig(episodes=3, spawner="curriculum"))] == \
        ["medium", "extreme", "medium"]
    with pytest.raises(ConfigError, match="spawner"):
        DatasetConfig(spawner="gentle")
    with pytest.raises(ConfigError, match="teacher"):
        DatasetConfig(teacher="mpc")
    with pytest.raises(ConfigError, match="episode_rule"):
        DatasetConfig(episode_rule="some")
    with pytest.raises(ConfigError, match="profiles"):
        DatasetConfig(profiles=("nightmare",))
    with pytest.raises(ConfigError, match="mix_expert_share"):
        DatasetConfig(mix_expert_share=1.5)


def test_curriculum_episodes_use_the_benchmarks_goal_sampling_on_seeds_of_their_own(covering):
    cfg = covering.config
    for (spawner, j), seed in zip(dataset.episode_plan(cfg), covering.episode_seed):
        world, s, goal = dataset.episode_setup(cfg, spawner, j)
        assert s == seed == derive_seed(cfg.seed, f"dataset/{spawner}", j)
        np.testing.assert_array_equal(goal, sample_goal(BenchConfig(seed=cfg.seed), f"dataset/{spawner}", j))
        assert world.spawner.config.profile == spawner
        np.testing.assert_allclose(covering.goal[covering.episode == list(covering.episode_seed).index(seed)][0], goal)
        # no benchmark episode of that block, under any of the first protocol seeds, has this seed or goal
        for bench_seed in range(5):
            for i in range(30):
                _, bseed, kw = make_episode(BenchConfig(seed=bench_seed), spawner, i)
                assert bseed != s and not np.allclose(kw["goal"], goal)
    assert [dataset.SPAWNER_NAMES[c] for c in covering.episode_spawner] == ["medium", "extreme"]


def test_the_trim_rule_drops_the_steps_into_each_collision(covering):
    cfg = DatasetConfig(trim_horizon=3, episode_rule="trim")
    S, W, C = SAFE, WARNING, COLLISION
    outcome = np.array([S, S, S, S, W, C, S, S, S, C, C, S], np.int8)
    keep = dataset.kept_steps(cfg, outcome, reached=False)
    # a decision goes when its own or next H − 1 = 2 outcomes hold a collision
    assert keep.tolist() == [1, 1, 1, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    assert dataset.kept_steps(replace(cfg, episode_rule="all"), outcome, False).all()
    assert not dataset.kept_steps(replace(cfg, episode_rule="reached-only"), outcome, False).any()
    assert dataset.kept_steps(replace(cfg, episode_rule="reached-only"), outcome, True).all()
    # on real episodes: trim keeps exactly the steps of `all` that the rule keeps, in the same episodes
    trimmed = dataset.generate(replace(covering.config, episode_rule="trim"), workers=1, progress=False)
    assert trimmed.outcome.tolist().count(COLLISION) == 0 and len(trimmed) <= len(covering)
    for e in np.unique(covering.episode):
        rows = covering.episode == e
        keep = dataset.kept_steps(trimmed.config, covering.outcome[rows], bool(covering.episode_reached[e]))
        np.testing.assert_array_equal(trimmed.step[trimmed.episode == e], covering.step[rows][keep])
        np.testing.assert_array_equal(trimmed.action[trimmed.episode == e], covering.action[rows][keep])


def test_the_oracle_teacher_sees_only_the_event_trigger(tmp_path):
    from era.controllers.oracle import OracleController

    cfg = DatasetConfig(episodes=1, max_steps=25, spawner="curriculum", teacher="oracle", episode_rule="all",
                        profiles=("extreme",))
    teacher, nominal = dataset.make_teacher(cfg)
    assert isinstance(teacher, OracleController) and teacher.config.sensing_radius == cfg.events.sensing_radius
    ds = dataset.generate(cfg, workers=1, progress=False)
    assert len(ds) == 25 and ds.config.teacher == "oracle"
    np.testing.assert_allclose(ds.action, ds.teacher_velocity - ds.nominal_velocity)
    np.testing.assert_allclose(ds.nominal_velocity, nominal_velocity(ds.goal - ds.ego_position, nominal))


def test_a_verified_era_teacher_gives_its_corrections_labelled_with_what_flew(tiny_checkpoint, small):
    base = DatasetConfig(episodes=1, max_steps=60, spawner="curriculum", profiles=("extreme",), teacher="era",
                         teacher_checkpoint=str(tiny_checkpoint[0]))
    every = dataset.generate(replace(base, episode_rule="all"), workers=1, progress=False)
    fixes = dataset.generate(replace(base, episode_rule="corrections"), workers=1, progress=False)
    # the same flight; the corrections are the steps the check overrode, with the command that flew
    teacher, _ = dataset.make_teacher(base)
    from era.world.rollout import run_episode

    world, seed, goal = dataset.episode_setup(base, "extreme", 0)
    run_episode(world, teacher, seed, base.max_steps, base.events, goal=goal)
    corrected = np.array(teacher.corrected)
    assert 0 < corrected.sum() < len(corrected) == len(every)
    np.testing.assert_array_equal(fixes.step, np.nonzero(corrected)[0])
    np.testing.assert_allclose(fixes.teacher_velocity, every.teacher_velocity[corrected])
    np.testing.assert_allclose(fixes.action, fixes.teacher_velocity - fixes.nominal_velocity)
    # aggregated with another set: every pair of both, episodes renumbered after the first set's
    both = dataset.merge([small, fixes])
    assert len(both) == len(small) + len(fixes) and len(both.episode_seed) == len(small.episode_seed) + 1
    assert set(both.episode[len(small):]) == {len(small.episode_seed)}
    np.testing.assert_array_equal(both.event_list(len(small)), fixes.event_list(0))
    with pytest.raises(ConfigError, match="teacher_checkpoint"):
        DatasetConfig(teacher="era")
    with pytest.raises(ConfigError, match="episode_rule"):
        DatasetConfig(episode_rule="corrections")


def test_cli_modes(tmp_path, capsys):
    from era.cli.main import main

    out = tmp_path / "paper.npz"
    assert main(["dataset", "--mode", "paper", "--episodes", "2", "--seed", "4", "--out", str(out), "--quiet",
                 "--workers", "1"]) == 0
    ds = dataset.load(out)
    assert ds.config == DatasetConfig.paper(episodes=2, seed=4)
    out2 = tmp_path / "cur.npz"
    assert main(["dataset", "--spawner", "curriculum", "--rule", "all", "--episodes", "1", "--max-steps", "40",
                 "--out", str(out2), "--quiet", "--workers", "1"]) == 0
    ds2 = dataset.load(out2)
    assert ds2.config.spawner == "curriculum" and ds2.config.episode_rule == "all" and len(ds2) == 40
    assert "medium: 40 pairs from 1/1 episodes" in capsys.readouterr().out


def test_a_data_set_can_fly_intruders_that_do_not_fly_straight():
    from era.train.config import DatasetConfig
    from era.train.dataset import SPAWNER_NAMES, episode_plan, generate

    cfg = DatasetConfig(spawner="pursuit", episodes=2, max_steps=60)
    assert episode_plan(cfg) == [("pursuit", 0), ("pursuit", 1)]
    ds = generate(cfg, workers=1, progress=False)
    assert set(ds.episode_spawner.tolist()) == {SPAWNER_NAMES.index("pursuit")} and len(ds) > 0
    mixed = DatasetConfig(spawner="curriculum", profiles=("medium", "manoeuvre", "gust"), episodes=3)
    assert [s for s, _ in episode_plan(mixed)] == ["medium", "manoeuvre", "gust"]
    with pytest.raises(ConfigError, match="profiles"):
        DatasetConfig(profiles=("medium", "expert"))
