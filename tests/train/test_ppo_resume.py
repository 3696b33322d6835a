"""PPO resumes: a run SIGKILLed after its first resume state, re-run on its folder, ends bit for bit where
the uninterrupted run ends (weights, statistics, snapshots, learning curve); a foreign, damaged or
other-config resume state is refused before anything is loaded."""

import json
import os
import shutil
import signal
import subprocess
import sys
import zipfile
from dataclasses import replace

import numpy as np
import pytest

from era.artifacts.io import file_sha256, load_arrays, save_arrays
from era.artifacts.outputs import OUTPUTS, check_output, is_own_unfinished
from era.cli.main import main
from era.controllers.mlp import load_policy
from era.errors import DataFormatError, InputError
from era.train import ppo_state
from era.train.config import PPOConfig
from era.train.ppo import train_ppo
from era.world.config import WorldConfig
from era.world.events import fixed_width, observe
from era.world.sim import World
from era.world.spawners.curriculum import CurriculumSpawner

pytestmark = pytest.mark.xdist_group("ppo-resume")  # one worker builds the reference and the killed run

#: Two rollouts of 256 steps; the resume state after the first, an evaluation after each.
CFG = PPOConfig(timesteps=512, n_envs=2, n_steps=128, batch_size=64, n_epochs=2, eval_every=256, eval_episodes=1,
                checkpoint_every=256, max_steps=100, hidden=(32, 32))

#: Trains CFG in a child process that stops (sleeps) right after its first resume state, to be SIGKILLed there.
CHILD = """
import sys, time
from era.train import ppo_state
from era.train.config import PPOConfig
from era.train.ppo import train_ppo
write = ppo_state.write_state
def write_then_wait(*args, **kwargs):
    path = write(*args, **kwargs)
    print("STATE", flush=True)
    time.sleep(600)
ppo_state.write_state = write_then_wait
train_ppo(CONFIG, sys.argv[1], progress=False)
"""


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo-ref") / "ppo"
    summary = train_ppo(CFG, out, progress=False)
    assert summary["resumed_from"] is None and summary["timesteps_reached"] == CFG.timesteps
    return out


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """A run SIGKILLed after writing its first resume state (step 256)."""
    out = tmp_path_factory.mktemp("ppo-killed") / "ppo"
    code = CHILD.replace("CONFIG", repr(CFG))
    proc = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, env=os.environ,
                            start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == b"STATE"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    return out


def copy_of(folder, tmp_path):
    dst = tmp_path / "ppo"
    shutil.copytree(folder, dst)
    return dst


def assert_same_run(a, b):
    pa, pb = load_policy(a, "ppo"), load_policy(b, "ppo")
    for x, y in zip((*pa.weights, *pa.biases, pa.obs_mean, pa.obs_std), (*pb.weights, *pb.biases, pb.obs_mean, pb.obs_std)):
        np.testing.assert_array_equal(x, y)
    assert (a / "learning_curve.csv").read_text() == (b / "learning_curve.csv").read_text()
    snaps = sorted(p.name for p in (a / "checkpoints").iterdir())
    assert snaps == sorted(p.name for p in (b / "checkpoints").iterdir()) == ["ppo_256", "ppo_512"]
    hashes = lambda root, rel: json.loads((root / rel / "manifest.json").read_text())["files"]  # noqa: E731
    for rel in (".", "checkpoints/ppo_256", "checkpoints/ppo_512"):
        assert hashes(a, rel) == hashes(b, rel), rel


def test_a_killed_run_resumes_bit_for_bit_to_the_uninterrupted_one(reference, killed, tmp_path, monkeypatch):
    state = ppo_state.read_state(killed, CFG)
    assert state.num_timesteps == 256 and not state.finished and not (killed / "manifest.json").exists()
    assert is_own_unfinished(killed, OUTPUTS["train-ppo"]) and check_output(killed, "train-ppo") == killed
    out = copy_of(killed, tmp_path)
    summary = train_ppo(CFG, out, progress=False)
    assert summary["resumed_from"] == 256 and summary["timesteps_reached"] == CFG.timesteps
    assert_same_run(reference, out)
    assert [r["timesteps"] for r in summary["curve"]] == [256, 512]  # the same evaluations, on the same episodes
    final = ppo_state.read_state(out, CFG)
    assert final.finished and final.num_timesteps == CFG.timesteps
    from stable_baselines3.common.vec_env import DummyVecEnv

    from era.train.ppo import _env_factory

    venv = DummyVecEnv([_env_factory(CFG, "easy", 0.05, i) for i in range(CFG.n_envs)])
    assert ppo_state.load_model(out, final, venv, CFG).num_timesteps == CFG.timesteps  # the saved model loads
    world = World(WorldConfig(), 3, CurriculumSpawner())
    world.reset(np.random.default_rng(1))
    policy = load_policy(out, "ppo")
    act = policy.forward(fixed_width(observe(world.state), policy.nearest, policy.goal_range))
    assert act.shape == (3, 3) and np.isfinite(act).all()  # the export acts
    from stable_baselines3 import PPO

    monkeypatch.setattr(PPO, "learn", lambda *a, **k: pytest.fail("a finished run was trained again"))
    again = train_ppo(CFG, out, progress=False)
    assert again["resumed_from"] == CFG.timesteps and again["curve"] == summary["curve"]
    assert_same_run(reference, out)


def test_the_reproduce_stage_resumes_its_half_written_ppo_folder(reference, killed, tmp_path):
    from era.reproduce.config import reproduce_profile
    from era.reproduce.layout import Layout
    from era.reproduce.pipeline import TrainTask, _train_group
    from era.reproduce.stages import StageStore

    cfg = replace(reproduce_profile("tiny"), ppo=CFG)
    store = StageStore.open(tmp_path / "run", cfg)
    lay = Layout(tmp_path / "run")
    shutil.copytree(killed, lay.ppo)
    _train_group(store, [("ppo", TrainTask("ppo", str(lay.ppo), cfg))], progress=False)
    assert store.info("ppo")["result"]["resumed_from"] == 256
    assert_same_run(reference, lay.ppo)


def resave_state(out, **meta_changes):
    """Rewrite ``state.npz`` (validly hashed) with some meta fields changed."""
    path = ppo_state.state_path(out)
    arrays, meta = load_arrays(path, ppo_state.KIND, ppo_state.VERSION)
    save_arrays(path, ppo_state.KIND, ppo_state.VERSION, arrays, {**meta, **meta_changes})


def test_a_foreign_damaged_or_other_config_state_is_refused_untouched(killed, tmp_path, capsys):
    out = copy_of(killed, tmp_path)
    path = ppo_state.state_path(out)
    zips = list((out / "resume").glob("*.zip"))
    assert len(zips) == 1
    before = {p: file_sha256(p) for p in out.rglob("*") if p.is_file()}
    with pytest.raises(InputError, match=r"another config \(seed 0 there, 1 here\)"):
        train_ppo(replace(CFG, seed=1), out, progress=False)
    rc = main(["train-ppo", "--timesteps", "512", "--envs", "2", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "another config" in err[0] and "n_steps 128 there, 1024 here" in err[0], err
    assert {p: file_sha256(p) for p in out.rglob("*") if p.is_file()} == before  # nothing loaded, nothing written

    blob = bytearray(path.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    path.write_bytes(bytes(blob))
    with pytest.raises(DataFormatError, match="state.npz"):
        ppo_state.read_state(out, CFG)
    path.write_bytes(bytes(blob[: len(blob) // 3]))  # truncated
    with pytest.raises(DataFormatError, match="state.npz"):
        ppo_state.read_state(out, CFG)
    save_arrays(path, "expert-dataset", 1, {"x": np.zeros(2)})
    with pytest.raises(DataFormatError, match="not an ERA 'era-ppo-resume' file"):
        ppo_state.read_state(out, CFG)
    save_arrays(path, ppo_state.KIND, 99, {"x": np.zeros(2)})
    with pytest.raises(DataFormatError, match="format version 99"):
        ppo_state.read_state(out, CFG)

    out = copy_of(killed, tmp_path / "b")
    resave_state(out, model={"file": zips[0].name, "sha256": "0" * 64})
    with pytest.raises(DataFormatError, match="model is missing or does not match its hash"):
        ppo_state.read_state(out, CFG)
    resave_state(out, model={"file": "../../elsewhere.zip", "sha256": file_sha256(zips[0])})
    with pytest.raises(DataFormatError, match="model is missing"):
        ppo_state.read_state(out, CFG)


def test_a_model_zip_with_other_pickled_fields_is_refused_not_unpickled(killed, tmp_path):
    out = copy_of(killed, tmp_path)
    model = next((out / "resume").glob("*.zip"))
    with zipfile.ZipFile(model) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    data = json.loads(entries["data"])
    data["surprise"] = {":type:": "<class 'object'>", ":serialized:": "gAROLg=="}  # pickle of None
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(model, "w") as z:
        for n, b in entries.items():
            z.writestr(n, b)
    resave_state(out, model={"file": model.name, "sha256": file_sha256(model)})
    state = ppo_state.read_state(out, CFG)
    with pytest.raises(DataFormatError, match=r"pickled fields ERA does not replace \(surprise\)"):
        train_ppo(CFG, out, progress=False)
    assert ppo_state.read_state(out, CFG).num_timesteps == state.num_timesteps  # left as it was


def test_force_starts_afresh(killed, tmp_path):
    out = copy_of(killed, tmp_path)
    tiny = replace(CFG, timesteps=256, checkpoint_every=1024)
    with pytest.raises(InputError, match="another config"):
        train_ppo(tiny, out, progress=False)
    summary = train_ppo(tiny, out, progress=False, fresh=True)
    assert summary["resumed_from"] is None and summary["timesteps_reached"] == 256
    assert not (out / "checkpoints").exists()  # the discarded run's snapshots went with it
    assert ppo_state.read_state(out, tiny).finished
