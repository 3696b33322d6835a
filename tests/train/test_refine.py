import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from era.artifacts.translog import TransitionLog
from era.codes import COLLISION, SAFE, WARNING
from era.controllers.era import coverage_teacher
from era.errors import ConfigError, DataFormatError, InputError
from era.retrieval import checkpoint
from era.retrieval.decide import decide, used_entries
from era.train.refine.config import RefineConfig
from era.train.refine.learner import EpisodeLearner as _EpisodeLearner
from era.train.refine.run import refine
from era.world.events import from_lists
from era.world.sim import StepOutcome


def outcome(kind, surface=2.0, goal=10.0):
    return StepOutcome(np.array([surface]), np.array([surface + 0.5]), np.array([kind], np.int8),
                       np.array([False]), np.array([False]), np.array([goal]))


class FakeController:
    """Hands the learner a prepared decision, as ERAController would after acting."""

    def __init__(self, ckpt, obs):
        self.last_decision = decide(ckpt, ckpt.era, obs, teacher=coverage_teacher(ckpt.era))


def engaged_obs(shift=0.0):
    ev = np.array([[0, 2.0 + shift, 0.5, 0, -3.0, 0, 0, 3.0, 0, 0, 20.0, 0, 0]])
    return from_lists([ev], np.array([[3.0, 0, 0]]), np.array([[20.0, 0, 0]]))


def fresh(tiny_checkpoint):
    return checkpoint.load(tiny_checkpoint[0])


@pytest.mark.parametrize("kind, factor", [(WARNING, 0.5), (COLLISION, 0.01), (SAFE, 1.0)])
def test_reliability_factors_hit_exactly_the_entries_used(tiny_checkpoint, kind, factor):
    ckpt = fresh(tiny_checkpoint)
    obs = engaged_obs()
    ctrl = FakeController(ckpt, obs)
    used = used_entries(ctrl.last_decision, 0)
    assert used.size >= 1
    before = ckpt.bank.reliability.copy()
    learner = _EpisodeLearner(ckpt, RefineConfig(), ctrl, 0, 10.0)
    learner(0, obs, ctrl.last_decision.command, outcome(kind))
    after = ckpt.bank.reliability
    expected = before.copy()
    expected[np.unique(used)] *= factor
    np.testing.assert_allclose(after, np.maximum(expected, np.where(expected < before, 1e-3, 0)), rtol=1e-6)
    changed = np.nonzero(after != before)[0]
    assert set(changed) <= set(used.tolist())


def test_growth_appends_only_safe_outcomes_and_merges_duplicates(tiny_checkpoint):
    ckpt = fresh(tiny_checkpoint)
    cfg = RefineConfig(growth_horizon=3)
    n0 = len(ckpt.bank)
    obs = [engaged_obs(0.3 * i) for i in range(8)]
    ctrls = [FakeController(ckpt, o) for o in obs]
    learner = _EpisodeLearner(ckpt, cfg, ctrls[0], 0, 10.0)
    kinds = [SAFE, SAFE, SAFE, WARNING, SAFE, SAFE, SAFE, SAFE]
    for t, (o, c, k) in enumerate(zip(obs, ctrls, kinds)):
        learner.ctrl = c
        learner(t, o, c.last_decision.command, outcome(k))
    # settled decisions: c=0 (steps 0-2 safe) yes; c=1..3 include the warning at 3: no; c=4 (4-6) and c=5 (5-7) yes
    assert learner.appended + learner.merged == 3
    new = np.nonzero(ckpt.bank.source == 1)[0]
    assert sorted(ckpt.bank.step[new].tolist()) == [0, 4, 5][: len(new)]
    np.testing.assert_allclose(ckpt.bank.z[new[0]], ctrls[0].last_decision.z[0])
    np.testing.assert_allclose(ckpt.bank.z_next[new[0]], ctrls[1].last_decision.z[0])
    # the very same decision again is a near-duplicate: merged, not appended
    size = len(ckpt.bank)
    again = _EpisodeLearner(ckpt, cfg, ctrls[0], 1, 10.0)
    for t in range(4):
        again(t, obs[0], ctrls[0].last_decision.command, outcome(SAFE))
    assert again.merged == 2 and again.appended == 0 and len(ckpt.bank) == size
    assert len(ckpt.bank) > n0


def test_capacity_replaces_the_least_reliable(tiny_checkpoint):
    ckpt = fresh(tiny_checkpoint)
    n = len(ckpt.bank)
    ckpt.bank.downweight(np.array([7]), 0.1)
    cfg = RefineConfig(growth_horizon=2, capacity=n, merge_distance2=0.0, replacement="least-reliable")
    obs = engaged_obs()
    ctrl = FakeController(ckpt, obs)
    learner = _EpisodeLearner(ckpt, cfg, ctrl, 3, 10.0)
    for t in range(3):
        learner(t, obs, ctrl.last_decision.command, outcome(SAFE))
    assert len(ckpt.bank) == n and learner.replaced == 2
    assert ckpt.bank.source[7] == 1 and ckpt.bank.episode[7] == 3


def test_bad_refine_settings(tiny_checkpoint, tmp_path):
    with pytest.raises(ConfigError, match="save_every"):
        RefineConfig(episodes=5, save_every=10)
    with pytest.raises(ConfigError, match="episodes"):
        RefineConfig(episodes=-1)
    with pytest.raises(ConfigError, match="growth_horizon"):
        RefineConfig(growth_horizon=1)
    run = tmp_path / "run"
    refine(tiny_checkpoint[0], RefineConfig(episodes=1, save_every=1, max_steps=30), run, progress=False)
    with pytest.raises(InputError, match="another configuration"):
        refine(tiny_checkpoint[0], RefineConfig(episodes=2, save_every=1, max_steps=30), run, progress=False)
    db = sqlite3.connect(tmp_path / "other.sqlite")
    db.executescript("CREATE TABLE meta(key TEXT, value TEXT); INSERT INTO meta VALUES ('format', 'era-transition-log'),"
                     " ('version', '99');")
    db.commit()
    db.close()
    with pytest.raises(DataFormatError, match="version '99'"):
        TransitionLog(tmp_path / "other.sqlite")
    (tmp_path / "junk.sqlite").write_bytes(b"definitely not sqlite" * 100)
    with pytest.raises(DataFormatError, match="not an ERA transition log"):
        TransitionLog(tmp_path / "junk.sqlite")


def test_refine_run_logs_every_episode_and_keeps_psi_contractive(tiny_checkpoint, tmp_path):
    run = tmp_path / "run"
    episodes = refine(tiny_checkpoint[0], RefineConfig(episodes=4, save_every=2, max_steps=120), run, progress=False)
    assert [e["episode"] for e in episodes] == [0, 1, 2, 3]
    assert all(e["psi_max_singular_value"] <= 0.99 + 1e-6 for e in episodes)
    for name in ("ep000", "ep002", "ep004"):
        c = checkpoint.load(run / name)
        assert c.meta["refinement_episodes"] == int(name[2:])
        assert np.linalg.svd(c.dynamics.psi, compute_uv=False).max() <= 0.99 + 1e-6
    assert len(checkpoint.load(run / "ep004").bank) == episodes[-1]["bank_size"]
    with TransitionLog(run / "transitions.sqlite") as log:
        tr = log.transitions(1)
        assert len(tr["events"]) == episodes[1]["steps"] and tr["actions"].shape == (episodes[1]["steps"], 3)
        for t in range(len(tr["events"]) - 1):  # E_{t+1} of a tuple is E_t of the next one
            np.testing.assert_array_equal(tr["next_events"][t], tr["events"][t + 1])
    assert (run / "training.csv").read_text().startswith("episode,profile,difficulty")
    assert (run / "training_dynamics.png").is_file()
    # the w/o R_phys ablation never touches Ψ
    run2 = tmp_path / "norphys"
    refine(tiny_checkpoint[0], RefineConfig(episodes=2, save_every=2, max_steps=120, use_rphys=False), run2, progress=False)
    np.testing.assert_array_equal(checkpoint.load(run2 / "ep002").dynamics.psi, tiny_checkpoint[1].dynamics.psi)


def _era(*args):
    return [sys.executable, "-m", "era.cli", *args]


def _log_rows(path):
    db = sqlite3.connect(path)
    tr = db.execute("SELECT * FROM transitions ORDER BY episode, step").fetchall()
    ep = db.execute("SELECT * FROM episodes ORDER BY episode").fetchall()
    db.close()
    return tr, [row[:-2] for row in ep]  # wall_s is a timing (and the content hash covers it)


def test_killed_refine_resumes_to_the_uninterrupted_result(tiny_checkpoint, tmp_path):
    # era refine's default mode is the improved one: hindsight relabelling from the truth ring, stalls, the gate
    args = ["refine", "--checkpoint", str(tiny_checkpoint[0]), "--episodes", "6", "--save-every", "2",
            "--max-steps", "250", "--quiet"]
    whole = tmp_path / "whole"
    assert subprocess.run(_era(*args, "--out", str(whole)), capture_output=True, timeout=600).returncode == 0
    cut = tmp_path / "cut"
    proc = subprocess.Popen(_era(*args, "--out", str(cut)), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while not (cut / "ep002" / "manifest.json").exists() and time.time() < deadline:
        time.sleep(0.02)
    time.sleep(0.3)  # into episode 3
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (cut / "ep006").exists()
    assert subprocess.run(_era(*args, "--out", str(cut)), capture_output=True, timeout=600).returncode == 0
    a, b = checkpoint.load(whole / "ep006"), checkpoint.load(cut / "ep006")
    assert (a.bank.source == 3).any()  # hindsight entries (online-oracle) were grown, and resumed exactly
    for name in ("z", "action", "reliability", "z_next", "source", "episode", "step"):
        np.testing.assert_array_equal(getattr(a.bank, name), getattr(b.bank, name))
    np.testing.assert_array_equal(a.dynamics.psi, b.dynamics.psi)
    assert _log_rows(whole / "transitions.sqlite") == _log_rows(cut / "transitions.sqlite")


def test_validation_measures_the_latent_model(tiny_checkpoint):
    from era.eval.validate import validate

    v = validate(checkpoint.load(tiny_checkpoint[0]), "medium", seed=5, max_steps=150)
    assert v.transitions > 0 and v.mse >= 0 and v.latent_variance > 0
    assert v.explained_variance <= 1.0 and 0 <= v.negative_delta_v_fraction <= 1
    assert len(v.delta_v) == v.steps and np.isfinite(v.delta_v).all()


def test_nearest_replacement_supersedes_the_closest_entry(tiny_checkpoint):
    ckpt = fresh(tiny_checkpoint)
    n = len(ckpt.bank)
    cfg = RefineConfig(growth_horizon=2, capacity=n, merge_distance2=0.0, replacement="nearest")
    obs = engaged_obs()
    ctrl = FakeController(ckpt, obs)
    nearest = int(ckpt.bank.search(ctrl.last_decision.z, 1)[1][0, 0])
    learner = _EpisodeLearner(ckpt, cfg, ctrl, 5, 10.0)
    for t in range(2):
        learner(t, obs, ctrl.last_decision.command, outcome(SAFE))
    assert len(ckpt.bank) == n and learner.replaced == 1
    assert ckpt.bank.source[nearest] == 1 and ckpt.bank.episode[nearest] == 5


def test_how_often_a_run_checkpoints_does_not_change_what_it_flies(tiny_checkpoint, tmp_path):
    """The coverage calibration is recomputed on its own cadence (recalibrate_every), never because
    a checkpoint was written, and a resumed run picks up the calibration it was flying with."""
    import shutil
    from dataclasses import replace

    from era.retrieval.calibration import calibrate
    from era.train.refine.state import FLIGHT_CALIBRATION_FILE

    ck = tiny_checkpoint[1]
    era = replace(ck.era, confidence_quantile=0.6)  # a threshold that often bites, so recalibrating matters
    source = tmp_path / "source"
    checkpoint.save(replace(ck, era=era, calibration=calibrate(ck.bank, ck.dynamics, ck.tau, era, 0,
                                                               (ck.calibration.feature_low, ck.calibration.feature_high))),
                    source)
    cfg = dict(episodes=3, max_steps=120, recalibrate_every=2)
    refine(source, RefineConfig(save_every=3, **cfg), tmp_path / "once", progress=False)
    refine(source, RefineConfig(save_every=1, **cfg), tmp_path / "often", progress=False)
    files = lambda run: {k: v for k, v in json.loads((run / "ep003" / "manifest.json").read_text())["files"].items()  # noqa: E731
                         if k not in ("refine_state.npz", FLIGHT_CALIBRATION_FILE)}
    assert files(tmp_path / "once") == files(tmp_path / "often")
    from era.retrieval.confidence import Calibration

    start = checkpoint.load(source).calibration.threshold
    flying = [Calibration.load(tmp_path / "often" / f"ep00{i}" / FLIGHT_CALIBRATION_FILE).threshold for i in (1, 2)]
    saved = checkpoint.load(tmp_path / "often" / "ep001").calibration.threshold
    assert flying[0] == start != saved  # episode 1 still flies the source's; the saved checkpoint is its own bank's
    assert flying[1] != start  # recalibrated after episode 2
    # killed after episode 1 (its later checkpoints gone): the resumed run ends where the whole one did
    resumed = tmp_path / "resumed"
    shutil.copytree(tmp_path / "often", resumed)
    for name in ("ep002", "ep003"):
        shutil.rmtree(resumed / name)
    assert (resumed / "ep001" / FLIGHT_CALIBRATION_FILE).is_file()
    refine(source, RefineConfig(save_every=1, **cfg), resumed, progress=False)
    assert files(resumed) == files(tmp_path / "often")
