"""Every kind of file ERA writes is refused, with a clear error, when truncated, bit-flipped,
from another version, or not ours; nothing is ever half loaded."""

import json
import shutil
import sqlite3

import pytest

from era.artifacts.io import read_json, write_json
from era.artifacts.translog import TransitionLog
from era.controllers.mlp import load_policy
from era.errors import DataFormatError
from era.retrieval import checkpoint
from era.train import dataset


def truncate(path):
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])


def flip(path, where=0.5):
    raw = bytearray(path.read_bytes())
    raw[int(len(raw) * where)] ^= 0x10
    path.write_bytes(bytes(raw))


def foreign(path):
    path.write_bytes(b"PK\x03\x04 definitely not an ERA file" * 10)


CORRUPTIONS = {"truncated": truncate, "bit-flipped": flip, "foreign": foreign}


@pytest.mark.parametrize("how", CORRUPTIONS)
def test_data_sets(tiny_dataset, tmp_path, how):
    path = tmp_path / "expert.npz"
    dataset.save(tiny_dataset, path)
    CORRUPTIONS[how](path)
    with pytest.raises(DataFormatError):
        dataset.load(path)


def checkpoint_files(tiny_checkpoint, tmp_path):
    """A refinement-run checkpoint (with its state file and an HNSW index) to corrupt."""
    from dataclasses import replace

    from era.train.refine.state import STATE_FILE, RefineState

    _, ckpt, _ = tiny_checkpoint
    ck = replace(ckpt, bank=ckpt.bank.with_backend("hnsw"))
    src = tmp_path / "ckpt"
    state = RefineState()
    checkpoint.save(ck, src, extras={STATE_FILE: state.save})
    return src


@pytest.mark.parametrize("name", ["manifest.json", "encoder.safetensors", "bank.npz", "dynamics.npz", "config.json",
                                  "index.npz", "refine_state.npz"])
@pytest.mark.parametrize("how", CORRUPTIONS)
def test_every_file_of_a_checkpoint(tiny_checkpoint, tmp_path, name, how):
    src = checkpoint_files(tiny_checkpoint, tmp_path)
    assert (src / name).is_file()
    CORRUPTIONS[how](src / name)
    with pytest.raises(DataFormatError, match=name.split(".")[0] if name != "manifest.json" else "manifest|checkpoint"):
        checkpoint.load(src, backend="hnsw")


@pytest.mark.parametrize("name", ["manifest.json", "policy.safetensors"])
@pytest.mark.parametrize("how", CORRUPTIONS)
def test_baseline_models(tiny_models, tmp_path, name, how):
    bad = tmp_path / "bc"
    shutil.copytree(tiny_models["bc"], bad)
    CORRUPTIONS[how](bad / name)
    with pytest.raises(DataFormatError):
        load_policy(bad, "bc")


def test_json_artefacts_carry_their_hash_version_and_format(tmp_path):
    path = tmp_path / "a.json"
    write_json(path, {"format": "era-thing", "version": 3, "rows": [1, 2.5, None]})
    assert read_json(path, "era-thing", 3, "thing")["rows"] == [1, 2.5, None]
    with pytest.raises(DataFormatError, match="version 3"):
        read_json(path, "era-thing", 4, "thing")
    with pytest.raises(DataFormatError, match="not an ERA thing"):
        read_json(path, "era-other", 3, "thing")
    data = json.loads(path.read_text())
    path.write_text(json.dumps({**data, "rows": [1, 2.6, None]}))  # one digit changed
    with pytest.raises(DataFormatError, match="content hash"):
        read_json(path, "era-thing", 3, "thing")
    for how in ("truncated", "foreign"):
        write_json(path, {"format": "era-thing", "version": 3, "rows": []})
        CORRUPTIONS[how](path)
        with pytest.raises(DataFormatError):
            read_json(path, "era-thing", 3, "thing")


def test_transition_logs(tmp_path, tiny_checkpoint):
    from era.train.refine.config import RefineConfig
    from era.train.refine.run import refine

    run = tmp_path / "run"
    refine(tiny_checkpoint[0], RefineConfig(episodes=2, save_every=1, max_steps=40), run, progress=False)
    log = run / "transitions.sqlite"
    with TransitionLog(log) as t:
        assert t.verify() == 2
    db = sqlite3.connect(log)  # one stored value of the first episode changed behind the log's back
    db.execute("UPDATE transitions SET reward = reward + 1e-9 WHERE episode = 0 AND step = 0")
    db.commit()
    db.close()
    with TransitionLog(log) as t, pytest.raises(DataFormatError, match="episode .* content hash"):
        t.verify()
    # resuming a run refuses a damaged log rather than building on it
    shutil.rmtree(run / "ep002")
    with pytest.raises(DataFormatError, match="content hash"):
        refine(tiny_checkpoint[0], RefineConfig(episodes=2, save_every=1, max_steps=40), run, progress=False)
    foreign(log)
    with pytest.raises(DataFormatError, match="not an ERA transition log"):
        TransitionLog(log)


def test_a_refinement_run_record_edited_by_hand_is_refused(tmp_path, tiny_checkpoint):
    from era.train.refine.config import RefineConfig
    from era.train.refine.run import refine

    run = tmp_path / "run"
    cfg = RefineConfig(episodes=1, save_every=1, max_steps=30)
    refine(tiny_checkpoint[0], cfg, run, progress=False)
    flip(run / "run.json", 0.3)
    with pytest.raises(DataFormatError):
        refine(tiny_checkpoint[0], cfg, run, progress=False)


def test_reproduce_markers_and_manifest(tmp_path):
    from era.reproduce.config import reproduce_profile
    from era.reproduce.stages import StageStore

    cfg = reproduce_profile("tiny")
    store = StageStore.open(tmp_path / "r", cfg)
    store.run("data", lambda: {"pairs": 3})
    assert StageStore.open(tmp_path / "r", cfg).done("data")
    marker = tmp_path / "r" / "stages" / "data.json"
    data = json.loads(marker.read_text())
    marker.write_text(json.dumps({**data, "result": {"pairs": 4}}))
    with pytest.raises(DataFormatError, match="stage marker"):
        store.done("data")
    flip(tmp_path / "r" / "manifest.json", 0.4)
    with pytest.raises(DataFormatError):
        StageStore.open(tmp_path / "r", cfg)


@pytest.mark.parametrize("compress", [False, True])
def test_a_flipped_byte_anywhere_loads_the_same_arrays_or_is_refused(tmp_path, compress):
    """Every byte of a small array file flipped in turn: the file either still holds the same
    content (a zip field nobody reads) or is refused as a DataFormatError, never another exception."""
    import numpy as np

    from era.artifacts.io import load_arrays, save_arrays

    arrays = {"a": np.arange(300.0), "b": np.ones((20, 3), np.float32)}
    data = save_arrays(tmp_path / "x.npz", "test-kind", 1, arrays, {"n": 3}, compress=compress).read_bytes()
    bad, refused = tmp_path / "bad.npz", 0
    for at in range(len(data)):
        blob = bytearray(data)
        blob[at] ^= 0xFF
        bad.write_bytes(bytes(blob))
        try:
            got, meta = load_arrays(bad, "test-kind", 1)
        except DataFormatError:
            refused += 1
            continue
        assert meta == {"n": 3} and all(np.array_equal(got[k], v) for k, v in arrays.items())
    assert refused > len(data) // 2
