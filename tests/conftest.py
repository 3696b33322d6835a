import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def tiny_dataset():
    """Four expert episodes: enough to train and hold out."""
    from era import dataset
    from era.config import DatasetConfig

    return dataset.generate(DatasetConfig(episodes=4, seed=2), workers=1, progress=False)


TINY_PRETRAIN = dict(epochs=2, hidden=32, latent_dim=16, batch_size=128)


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
