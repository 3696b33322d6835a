import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


#: The suite runs on every core (pytest-xdist, ``addopts`` in pyproject.toml). Tests marked
#: ``xdist_group("ray-and-reproduction")`` run on one worker, one after another: no two Ray clusters
#: start at once, and the tiny reproduction they share is built where it is read, with no worker
#: idle while another builds it.


def shared_root(tmp_path_factory):
    """The test session's folder, shared by all its pytest-xdist workers."""
    import os

    root = tmp_path_factory.getbasetemp()
    return root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root


def built_once(tmp_path_factory, name, build):
    """The folder ``name``, built by ``build(path)`` once for the whole test session however many
    pytest-xdist workers share it: the first to arrive builds it under a file lock, the others
    wait and read the finished folder (an unfinished one, from a build that failed, is rebuilt)."""
    import shutil

    from filelock import FileLock

    root = shared_root(tmp_path_factory)
    path, done = root / name, root / f"{name}.done"
    with FileLock(str(root / f"{name}.lock")):
        if not done.exists():
            if path.exists():
                shutil.rmtree(path)
            build(path)
            done.touch()
    return path


@pytest.fixture(scope="session", autouse=True)
def private_cache(tmp_path_factory):
    """Compiled acados solvers go to a cache of the test session's own."""
    import os

    old = os.environ.get("ERA_CACHE_DIR")
    os.environ["ERA_CACHE_DIR"] = str(tmp_path_factory.mktemp("era-cache"))
    yield
    if old is None:
        os.environ.pop("ERA_CACHE_DIR", None)
    else:
        os.environ["ERA_CACHE_DIR"] = old


@pytest.fixture(scope="session")
def tiny_dataset():
    """Four expert episodes of the paper's set: enough to train and hold out."""
    from era.train import dataset
    from era.train.config import DatasetConfig

    return dataset.generate(DatasetConfig.paper(episodes=4, seed=2), workers=1, progress=False)


@pytest.fixture(scope="session")
def tiny_reproduction(tmp_path_factory):
    """One uninterrupted ``era reproduce --profile tiny --only table2`` run (every training stage and
    Table II), shared by the tests that compare what another run wrote with it: the crash test's
    reference, the failed-and-resumed run's and the Ray run's."""
    from era.reproduce.config import reproduce_profile
    from era.reproduce.pipeline import reproduce

    return built_once(tmp_path_factory, "tiny-reproduction",
                      lambda path: reproduce(reproduce_profile("tiny"), path, only=("table2",), progress=False))


TINY_PRETRAIN = dict(epochs=2, hidden=32, latent_dim=16, batch_size=128)
TINY_PPO = dict(timesteps=512, n_envs=2, n_steps=128, batch_size=64, n_epochs=2, eval_every=256,
                eval_episodes=1, checkpoint_every=512, max_steps=100, hidden=(32, 32))


@pytest.fixture(scope="session")
def tiny_checkpoint(tiny_dataset, tmp_path_factory):
    """A small ERA checkpoint directory (latent dim 16) and its in-memory twin, flying the unverified
    pipeline (the tests of the forecast's check turn it on: ``ERAController(ckpt, verify=True)``)."""
    from era.retrieval import checkpoint
    from era.retrieval.config import ERAConfig, PretrainConfig
    from era.train.pretrain import build_checkpoint

    cfg = PretrainConfig(**TINY_PRETRAIN, era=ERAConfig(verify=False))
    ckpt, result = build_checkpoint(tiny_dataset, cfg, progress=False)
    path = tmp_path_factory.mktemp("ckpt") / "era0"
    checkpoint.save(ckpt, path)
    return path, ckpt, result


@pytest.fixture(scope="session")
def tiny_models(tiny_dataset, tmp_path_factory):
    """Tiny trained BC and PPO model directories, by method name."""
    from era.train.bc import save_bc, train_bc
    from era.train.config import BCConfig, PPOConfig
    from era.train.ppo import train_ppo

    root = tmp_path_factory.mktemp("models")
    policy, history = train_bc(tiny_dataset, BCConfig(epochs=2, hidden=(32, 32)), progress=False)
    save_bc(policy, history, root / "bc")
    train_ppo(PPOConfig(**TINY_PPO), root / "ppo", progress=False)
    return {"bc": root / "bc", "ppo": root / "ppo"}


@pytest.fixture(scope="session")
def controller_options(tiny_checkpoint, tiny_models):
    """Options that let every registered controller be built."""
    def options(name):
        opts = {"checkpoint": str(tiny_checkpoint[0])}
        if name in tiny_models:
            opts["model"] = str(tiny_models[name])
        return opts

    return options


def busy_observations(batch=5, steps=25):
    """Observations of ``steps`` steps of a curriculum world flown straight: scenes with intruders."""
    import numpy as np

    from era.world.config import WorldConfig
    from era.world.events import observe
    from era.world.sim import World
    from era.world.spawners.curriculum import CurriculumSpawner

    world = World(WorldConfig(), batch, CurriculumSpawner())
    world.reset(np.random.default_rng(4))
    out = []
    for _ in range(steps):
        world.step(np.tile([3.0, 1.0, 0.0], (batch, 1)))
        out.append(observe(world.state))
    return out


CHROMIUM = "/usr/bin/chromium"
BROWSER_ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


@pytest.fixture(scope="session")
def chromium(tmp_path_factory):
    """The system Chromium for the browser tests (driven by playwright, which cannot download
    its own browser here). Where it is missing and we are root, Debian's ``chromium`` is
    installed (``apt-get``, about a minute, once); only where no browser can be had do the
    browser tests skip, saying why."""
    import os
    import shutil
    import subprocess

    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("playwright is not installed: pip install -e '.[test]'")
    from filelock import FileLock

    with FileLock(str(shared_root(tmp_path_factory) / "chromium.lock")):  # one worker installs it, once
        path = CHROMIUM if os.path.exists(CHROMIUM) else shutil.which("chromium")
        if path is None:
            if os.geteuid() != 0 or shutil.which("apt-get") is None:
                pytest.skip(f"no Chromium at {CHROMIUM}, and no root apt-get to install it")
            print("\ninstalling Debian's chromium for the browser tests (about a minute) ...", flush=True)
            env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
            r = subprocess.run("apt-get update -qq && apt-get install -y -qq chromium", shell=True, env=env,
                               capture_output=True, text=True, timeout=1200)
            path = CHROMIUM if os.path.exists(CHROMIUM) else shutil.which("chromium")
            if r.returncode or path is None:
                pytest.skip(f"could not install chromium (apt-get exit {r.returncode}): {r.stderr.strip()[-300:]}")
    return path


def einsum_sums_as_the_kernels():
    """Whether this CPU's NumPy sums a 3-vector's squared norm in ``einsum`` as ``(x² + z²) + y²`` and a
    5-term contraction in turn, the order the compiled forecast reproduces (NumPy's SIMD dispatch picks
    the order by CPU; where it differs the kernels and NumPy agree to the last bit or two, not bit for bit)."""
    import numpy as np

    v = np.random.default_rng(0).normal(size=(4096, 3))
    x, y, z = (v[:, j] * v[:, j] for j in range(3))
    w, a = np.random.default_rng(1).random((512, 5, 1)), np.random.default_rng(2).normal(size=(512, 5, 3))
    turn = sum(w[:, r] * a[:, r] for r in range(5))
    return (np.array_equal(np.einsum("bk,bk->b", v, v), (x + z) + y)
            and np.array_equal(np.einsum("nrc,nrj->ncj", w, a)[:, 0], turn))


#: The compiled forecast's tests compare it with NumPy bit for bit where NumPy sums as it does.
needs_kernel_order = pytest.mark.skipif(not einsum_sums_as_the_kernels(),
                                        reason="this CPU's NumPy einsum sums in another order than the compiled forecast")
