import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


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
    """Four expert episodes: enough to train and hold out."""
    from era import dataset
    from era.config import DatasetConfig

    return dataset.generate(DatasetConfig(episodes=4, seed=2), workers=1, progress=False)


TINY_PRETRAIN = dict(epochs=2, hidden=32, latent_dim=16, batch_size=128)
TINY_PPO = dict(timesteps=512, n_envs=2, n_steps=128, batch_size=64, n_epochs=2, eval_every=256,
                eval_episodes=1, checkpoint_every=512, max_steps=100, hidden=(32, 32))


@pytest.fixture(scope="session")
def tiny_checkpoint(tiny_dataset, tmp_path_factory):
    """A small ERA checkpoint directory (latent dim 16) and its in-memory twin."""
    from era import checkpoint
    from era.config import PretrainConfig
    from era.pretrain import build_checkpoint

    ckpt, result = build_checkpoint(tiny_dataset, PretrainConfig(**TINY_PRETRAIN), progress=False)
    path = tmp_path_factory.mktemp("ckpt") / "era0"
    checkpoint.save(ckpt, path)
    return path, ckpt, result


@pytest.fixture(scope="session")
def tiny_models(tiny_dataset, tmp_path_factory):
    """Tiny trained BC and PPO model directories, by method name."""
    from era.config import BCConfig, PPOConfig
    from era.train.bc import save_bc, train_bc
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
