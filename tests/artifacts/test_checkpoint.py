import json
from pathlib import Path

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


#: Checkpoints' ``config.json`` as ERA wrote them before the search had a config of its own (the
#: verification's ``planner`` an OracleConfig, with its sensing radius): the demo's format (verified,
#: defaults) and a custom search (``horizon`` 1.0, ``check_every`` 2, ``margin`` 0.1, sensing radius 5 m,
#: the wide search on warning), over the stored checkpoint ``tests/train/data/refine_paper/source``.
BEFORE_SEARCH_CONFIG = Path(__file__).parent / "data" / "before_search_config"
SOURCE = Path(__file__).parents[1] / "train" / "data" / "refine_paper" / "source"


@pytest.mark.parametrize("written", ["verified", "custom"])
def test_a_checkpoint_written_before_the_search_config_loads_and_flies_as_it_did(tmp_path, written):
    import shutil

    import numpy as np

    from era.artifacts.io import file_sha256, write_json
    from era.controllers.era import ERAController
    from era.forecast.config import SearchConfig
    from era.world.config import WorldConfig
    from era.world.rollout import run_episode
    from era.world.sim import World
    from era.world.spawners.config import CurriculumConfig
    from era.world.spawners.curriculum import CurriculumSpawner

    old = shutil.copytree(SOURCE, tmp_path / "old")
    shutil.copyfile(BEFORE_SEARCH_CONFIG / f"{written}.json", old / "config.json")
    manifest = json.loads((old / "manifest.json").read_text())
    manifest["files"]["config.json"] = file_sha256(old / "config.json")
    write_json(old / "manifest.json", manifest)
    stored = json.loads((old / "config.json").read_text())["era"]["verification"]["planner"]
    assert "sensing_radius" in stored  # the format before the split

    ckpt = checkpoint.load(old)
    planner = ckpt.era.verification.planner
    assert type(planner) is SearchConfig and ckpt.era.verify
    expected = SearchConfig(horizon=1.0, check_every=2, margin=0.1) if written == "custom" else SearchConfig()
    assert planner == expected and type(ckpt.pretrain.era.verification.planner) is SearchConfig
    assert (ckpt.era.verification.search_trigger == "warning") == (written == "custom")
    again = checkpoint.load(checkpoint.save(ckpt, tmp_path / "today"))  # written in today's format
    assert "sensing_radius" not in json.loads((tmp_path / "today" / "config.json").read_text())["era"]["verification"]["planner"]
    assert again.era == ckpt.era

    def fly(c):
        world = World(WorldConfig(), 1, CurriculumSpawner(CurriculumConfig(profile="extreme")))
        rec = run_episode(world, ERAController(c), 3, 60, keep_traces=True)
        return np.array([t["command"] for t in rec.traces]), [t.get("verification") for t in rec.traces]

    (a, va), (b, vb) = fly(ckpt), fly(again)
    np.testing.assert_array_equal(a, b)
    assert va == vb and any(v and v["searched"] for v in va)  # the wide search ran, on the stored settings
