import json
import zipfile

import numpy as np
import pytest

from era import dataset
from era.actions import nominal_velocity
from era.config import DatasetConfig
from era.errors import DataFormatError
from era.io import save_arrays


@pytest.fixture(scope="module")
def small():
    return dataset.generate(DatasetConfig(episodes=3, max_steps=1000, seed=4), workers=1, progress=False)


def test_pairs_are_residuals_of_the_teacher(small):
    assert len(small) > 300 and small.episode_kept.all()
    np.testing.assert_allclose(small.action, small.teacher_velocity - small.nominal_velocity)
    gd = small.goal - small.ego_position
    np.testing.assert_allclose(small.nominal_velocity, nominal_velocity(gd, small.config.teacher.nominal))
    empty = small.counts == 0
    assert empty.any() and (~empty).any()
    np.testing.assert_allclose(small.action[empty], 0.0, atol=1e-12)  # nothing in range: no avoidance
    obs = small.observations(np.arange(10))
    assert obs.events.shape[0] == 10 and obs.counts.tolist() == small.counts[:10].tolist()
    np.testing.assert_allclose(obs.events[0][obs.mask[0]], small.event_list(0))


def test_same_seed_same_data(small):
    again = dataset.generate(DatasetConfig(episodes=3, max_steps=1000, seed=4), workers=2, progress=False)
    np.testing.assert_array_equal(small.action, again.action)
    np.testing.assert_array_equal(small.events, again.events)


def test_round_trip(small, tmp_path):
    path = tmp_path / "ds.npz"
    dataset.save(small, path)
    back = dataset.load(path)
    assert back.config == small.config and len(back) == len(small)
    for name in ("events", "offsets", "action", "episode", "step", "ego_position"):
        np.testing.assert_array_equal(getattr(back, name), getattr(small, name))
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
