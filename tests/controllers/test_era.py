import json
from dataclasses import replace

import numpy as np
import pytest

from era.artifacts import checkpoint
from era.controllers.era import ERAController
from era.errors import DataFormatError
from era.retrieval.decide import decide
from era.world.actions import nominal_velocity
from era.world.config import WorldConfig
from era.world.events import from_lists, observe
from era.world.sim import World
from era.world.spawners.curriculum import CurriculumSpawner


def busy_observations(batch=5, steps=25):
    world = World(WorldConfig(), batch, CurriculumSpawner())
    world.reset(np.random.default_rng(4))
    out = []
    for _ in range(steps):
        world.step(np.tile([3.0, 1.0, 0.0], (batch, 1)))
        out.append(observe(world.state))
    return out


def test_empty_event_list_flies_nominal_without_retrieval(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    obs = from_lists([np.zeros((0, 13))] * 2, np.zeros((2, 3)), np.array([[10.0, 0, 0], [0, 20.0, 0]]))
    ctrl = ERAController(ckpt)
    ctrl.reset(0, 2)
    cmd, traces = ctrl.act_with_trace(obs)
    np.testing.assert_allclose(cmd, nominal_velocity(obs.goal_delta, ckpt.era.nominal))
    assert ctrl.stats()["retrievals"] == 0 and traces[0]["engaged"] is False and traces[0]["candidates"] == []


def test_decision_follows_the_pipeline_and_the_trace_explains_it(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    obs = [o for o in busy_observations() if o.mask.any(axis=1).all()][0]
    ctrl = ERAController(ckpt)
    ctrl.reset(0, obs.batch_size)
    cmd, traces = ctrl.act_with_trace(obs)
    assert np.isfinite(cmd).all() and np.all(np.linalg.norm(cmd, axis=1) <= ckpt.era.v_max + 1e-9)
    retrieved = decide(ckpt, replace(ckpt.era, confidence_fallback=False), obs)
    for b, t in enumerate(traces):
        assert t["engaged"] and len(t["candidates"]) == ckpt.era.k
        w = [c["weight"] for c in t["candidates"]]
        assert sum(w) == pytest.approx(1.0, abs=1e-6)
        d = [c["distance"] for c in t["candidates"]]
        assert d == sorted(d)
        for c in t["candidates"]:
            assert c["source"] == "expert" and c["accepted"] == (c["delta_v"] < 0 or t["fallback"])
            assert not c["gated"]  # ERA-0: every reliability is 1
            np.testing.assert_allclose(c["action"], ckpt.bank.action[c["index"]])
        acc = [c for c in t["candidates"] if c["accepted"] and c["cluster"] == t["chosen_cluster"]]
        fused = sum(np.array(c["action"]) * c["weight"] for c in acc) / sum(c["weight"] for c in acc)
        np.testing.assert_allclose(retrieved.residual[b], fused, rtol=1e-5, atol=1e-6)
        assert 0.0 <= t["confidence"] <= 1.0
        if t["fallback_reason"] is None:  # the retrieved action flies
            assert t["confidence"] >= ckpt.calibration.threshold and t["fallback_command"] is None
            np.testing.assert_allclose(t["residual"], fused, rtol=1e-5, atol=1e-6)
            assert sum(c["used_weight"] for c in t["candidates"]) == pytest.approx(1.0)
        else:  # the coverage fallback flies instead, and says so
            assert t["fallback_reason"] in ("low-confidence", "out-of-range")
            assert t["confidence"] < ckpt.calibration.threshold and (t["confidence"] == 0) >= (
                t["fallback_reason"] == "out-of-range")
            assert t["fallback_command"] in ("vpf", "brake") and not any(c["used"] for c in t["candidates"])
        np.testing.assert_allclose(t["command"], cmd[b])
    json.dumps(traces)  # traces are plain JSON


def test_ablation_switches_change_the_pipeline(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    obs = busy_observations()[-1]
    plain = decide(ckpt, ERAController(ckpt, cws=False).config, obs)
    assert (plain.cluster == -1).all()
    nofilter = decide(ckpt, ERAController(ckpt, stability_filter=False).config, obs)
    assert nofilter.accepted.all() and not nofilter.fallback.any()


def test_checkpoint_round_trip_gives_bit_identical_actions(tiny_checkpoint, tmp_path):
    path, ckpt, _ = tiny_checkpoint
    loaded = checkpoint.load(path)
    for obs in busy_observations(steps=10):
        a = decide(ckpt, ckpt.era, obs).command
        b = decide(loaded, loaded.era, obs).command
        np.testing.assert_array_equal(a, b)
    faiss = checkpoint.load(path, backend="faiss-flat")
    obs = busy_observations(steps=10)[-1]
    np.testing.assert_allclose(decide(faiss, faiss.era, obs).command, decide(ckpt, ckpt.era, obs).command, atol=1e-6)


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


def test_pretraining_is_reproducible(tiny_dataset):
    from conftest import TINY_PRETRAIN
    from era.train.config import PretrainConfig
    from era.train.pretrain import build_checkpoint

    a, ra = build_checkpoint(tiny_dataset, PretrainConfig(**TINY_PRETRAIN), progress=False)
    b, rb = build_checkpoint(tiny_dataset, PretrainConfig(**TINY_PRETRAIN), progress=False)
    for name, arr in a.encoder.as_dict().items():
        np.testing.assert_array_equal(arr, getattr(b.encoder, name))
    np.testing.assert_array_equal(a.bank.z_next, b.bank.z_next)
    assert ra.history == rb.history
    assert ra.history[-1]["train_loss"] < ra.history[0]["train_loss"]
    r = ra.report
    assert r["bank_size"] == int((tiny_dataset.counts > 0).sum()) and r["psi_max_singular_value"] <= 0.99 + 1e-6
    assert -1 <= r["heldout_latent_dphys_pearson"] <= 1
    # the confidence calibration is made with the bank, seeded
    np.testing.assert_array_equal(a.calibration.nn_distances, b.calibration.nn_distances)
    assert a.calibration.threshold == b.calibration.threshold == r["confidence_calibration"]["threshold"]
    assert a.calibration.bank_size == len(a.bank)
