import json
import os
import subprocess
import sys

import numpy as np
import pytest

from era.controllers.mlp import load_policy
from era.errors import ConfigError, DataFormatError, InputError
from era.train import dataset
from era.world.config import WorldConfig
from era.world.events import fixed_width, observe
from era.world.rollout import run_episode
from era.world.sim import World
from era.world.spawners.curriculum import CurriculumSpawner
from utils import fixed


def test_bc_training_reduces_the_loss(tiny_dataset):
    from era.train.bc import train_bc
    from era.train.config import BCConfig

    _, history = train_bc(tiny_dataset, BCConfig(epochs=4, hidden=(32, 32)), progress=False)
    assert history[-1]["train_loss"] < history[0]["train_loss"]
    assert history[-1]["heldout_loss"] < history[0]["heldout_loss"]


def test_bc_bad_inputs(tiny_dataset, tmp_path):
    from era.train.bc import train_bc
    from era.train.config import BCConfig

    for f in (0.0, 1.5, -0.25):
        with pytest.raises(ConfigError, match="fraction"):
            BCConfig(fraction=f)
    np.savez(tmp_path / "foreign.npz", x=np.zeros(2))
    with pytest.raises(DataFormatError):
        dataset.load(tmp_path / "foreign.npz")
    one_episode = dataset.subset_episodes(tiny_dataset, 0.25, 0)
    empty = dataset.replace(one_episode, **{k: getattr(one_episode, k)[:0] for k in (
        "ego_position", "ego_velocity", "goal", "teacher_velocity", "nominal_velocity", "action", "episode", "step")},
        events=one_episode.events[:0], offsets=one_episode.offsets[:1])
    with pytest.raises(InputError, match="no pairs"):
        train_bc(empty, BCConfig(epochs=1))


def test_policy_of_another_width_is_refused(tiny_models, tmp_path):
    with pytest.raises(InputError, match="nearest = 4"):
        load_policy(tiny_models["bc"], "bc", nearest=4)
    with pytest.raises(DataFormatError, match="a 'bc' model, expected 'ppo'"):
        load_policy(tiny_models["bc"], "ppo")
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(tiny_models["bc"], bad)
    m = json.loads((bad / "manifest.json").read_text())
    (bad / "manifest.json").write_text(json.dumps({**m, "nearest": 3, "width": 3 * 14 + 6}))
    with pytest.raises(DataFormatError, match="content hash"):  # edited by hand
        load_policy(bad)
    from era.artifacts.io import write_json

    write_json(bad / "manifest.json", {**m, "nearest": 3, "width": 3 * 14 + 6})  # consistent, but wrong weights
    with pytest.raises(DataFormatError, match="input width"):
        load_policy(bad)


def test_ppo_timesteps_must_be_positive():
    from era.train.config import PPOConfig

    for t in (0, -5):
        with pytest.raises(ConfigError, match="timesteps"):
            PPOConfig(timesteps=t)


def test_ppo_export_acts_like_the_sb3_model(tmp_path):
    from conftest import TINY_PPO
    from era.train.config import PPOConfig
    from era.train.ppo import train_ppo

    path = tmp_path / "ppo"
    _, model, venv = train_ppo(PPOConfig(**TINY_PPO), path, progress=False, return_model=True)
    policy = load_policy(path, "ppo")
    venv.training = False
    world = World(WorldConfig(), 4, CurriculumSpawner())
    world.reset(np.random.default_rng(1))
    for _ in range(30):
        world.step(np.tile([3.0, 1.0, 0.0], (4, 1)))
    obs = observe(world.state)
    x = fixed_width(obs, policy.nearest, policy.goal_range)
    sb3, _ = model.predict(venv.normalize_obs(x), deterministic=True)
    np.testing.assert_allclose(policy.forward(x), np.clip(sb3, -1, 1) * 5.0, rtol=1e-4, atol=1e-4)
    assert (path / "learning_curve.png").is_file() and (path / "learning_curve.csv").is_file()
    from era.train.ppo_state import RESUME_DIR

    pickle_based = [p.relative_to(path) for p in path.rglob("*") if p.is_file() and p.name.endswith((".pkl", ".zip"))]
    assert [p.parent.as_posix() for p in pickle_based] == [RESUME_DIR], pickle_based  # SB3's zip: the resume state only
    assert load_policy(next((path / "checkpoints").iterdir()), "ppo").nearest == policy.nearest


def test_mpc_steers_around_a_static_sphere_on_the_straight_path():
    from era.controllers.mpc import MPCController

    ctrl = MPCController()
    world = World(WorldConfig(), 1, None)
    rec = run_episode(world, ctrl, 0, 600, start=np.array([0.0, 0, 1.5]), goal=np.array([30.0, 0, 1.5]),
                      fixed=fixed(([15.0, 0, 1.5], [0, 0, 0], 2)))
    assert rec.reached and rec.min_surface.min() > 0.0
    assert np.abs(rec.positions[:, 1:] - [0, 1.5]).max() > 0.5  # it left the straight line
    assert ctrl.stats()["failures"] == 0


def test_mpc_keeps_above_the_ground_and_below_a_ceiling():
    from era.controllers.mpc import MPCController

    ctrl = MPCController()
    # a goal under the ground pulls it down: the ground constraint holds it up (centre >= r + margin)
    rec = run_episode(World(WorldConfig(), 1, None), ctrl, 0, 300, start=np.array([0.0, 0, 1.5]),
                      goal=np.array([30.0, 0, -3.0]))
    z = rec.positions[:, 2]
    assert (z - 0.25 > 0).all() and z[-100:].min() > 0.4 and z[-1] < 1.0  # pressed against its bound, not through
    rec = run_episode(World(WorldConfig(ceiling=4.0), 1, None), ctrl, 0, 300, start=np.array([0.0, 0, 1.5]),
                      goal=np.array([30.0, 0, 9.0]))
    z = rec.positions[:, 2]
    assert (z + 0.25 < 4.0).all() and z[-1] > 3.0
    assert ctrl.stats()["failures"] == 0


def test_mpc_solver_is_cached_and_reused_by_another_process():
    from era.controllers.mpc import MPCController

    MPCController()  # built (or loaded) here
    code = "from era.controllers.mpc import MPCController; print(MPCController().built)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=os.environ, timeout=120)
    assert r.returncode == 0 and r.stdout.strip().splitlines()[-1] == "False"


def test_an_mpc_in_the_process_leaves_faiss_its_own_blas():
    """Table IV builds the MPC and Table V then searches FAISS indices in the same process: acados's
    libraries must not lend FAISS qpOASES's naive sgemm_ (it crashed the full reproduction)."""
    code = """
import numpy as np
from era.controllers.mpc import MPCController
MPCController()
import faiss
rng = np.random.default_rng(0)
xb, xq = rng.standard_normal((3000, 32), dtype=np.float32), rng.standard_normal((5000, 32), dtype=np.float32)
index = faiss.IndexFlatL2(32)
index.add(xb)
_, found = index.search(xq, 5)  # 5000 queries: FAISS's BLAS path, in blocks of 4096
d2 = (xq ** 2).sum(1)[:, None] + (xb ** 2).sum(1)[None] - 2 * xq @ xb.T
print((found == np.argsort(d2, 1)[:, :5]).mean())
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=os.environ, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert float(r.stdout.split()[-1]) > 0.999


def test_mpc_failed_solve_brakes_and_is_counted():
    from era.controllers.mpc import MPCController

    ctrl = MPCController()
    ctrl.reset(0, 1)

    class Broken:
        def __getattr__(self, name):
            return getattr(ctrl_solver, name)

        def solve(self):
            return 4

        def get(self, k, field):
            return np.full(3, np.nan)

    ctrl_solver, ctrl.solver = ctrl.solver, Broken()
    world = World(WorldConfig(), 1, CurriculumSpawner())
    world.reset(np.random.default_rng(0))
    world.state.ego_vel[:] = [4.0, 0, 0]
    cmd = ctrl.act(observe(world.state))
    assert np.isfinite(cmd).all() and np.linalg.norm(cmd) == pytest.approx(4.0 - 10.0 * 0.05)
    assert ctrl.stats()["failures"] == 1
