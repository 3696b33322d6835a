import json

import pytest

from era.errors import DataFormatError
from era.retrieval import checkpoint


def test_corrupted_or_foreign_checkpoints_are_refused(tiny_checkpoint, tmp_path):
    import shutil

    path, _, _ = tiny_checkpoint

    def copy(name):
        dst = tmp_path / name
        shutil.copytree(path, dst)
        return dst

    c = copy("flipped")
    raw = bytearray((c / "bank.npz").read_bytes())
    raw[len(raw) // 2] ^= 0x01
    (c / "bank.npz").write_bytes(bytes(raw))
    with pytest.raises(DataFormatError, match="bank.npz does not match its hash"):
        checkpoint.load(c)
    from era.artifacts.io import write_json

    c = copy("edited")  # a hand edit (or a flipped bit) in the manifest itself
    m = json.loads((c / "manifest.json").read_text())
    (c / "manifest.json").write_text(json.dumps({**m, "tau": 0.5}))
    with pytest.raises(DataFormatError, match="content hash"):
        checkpoint.load(c)
    c = copy("version")
    write_json(c / "manifest.json", {**m, "version": 99})
    with pytest.raises(DataFormatError, match="checkpoint format version 99"):
        checkpoint.load(c)
    c = copy("dim")
    write_json(c / "manifest.json", {**m, "latent_dim": 128})
    with pytest.raises(DataFormatError, match="latent dimension"):
        checkpoint.load(c)
    c = copy("missing")
    (c / "dynamics.npz").unlink()
    with pytest.raises(DataFormatError, match="missing dynamics.npz"):
        checkpoint.load(c)
    with pytest.raises(DataFormatError, match="no manifest"):
        checkpoint.load(tmp_path)
