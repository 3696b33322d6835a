"""Coverage-aware confidence, the reliability gate and the coverage fallback (era.retrieval.confidence)."""

import json
from dataclasses import replace

import numpy as np
import pytest

from era.config import from_dict, to_dict
from era.controllers.era import ERAController, coverage_teacher
from era.controllers.vpf import VPFController
from era.errors import ConfigError
from era.eval.metrics import ROW_COLUMNS, block_row, episode_metrics
from era.retrieval import checkpoint
from era.retrieval.calibration import calibrate, fingerprint, heldout_neighbours, refreshed
from era.retrieval.confidence import fallback_commands, predicted_clearance
from era.retrieval.config import CoverageFallbackConfig, ERAConfig
from era.retrieval.decide import decide, used_entries
from era.world.events import from_lists


def scene(events, v_ego=(3.0, 0.0, 0.0), goal=(20.0, 0.0, 0.0)):
    """One observation from [n,7] rows (type, Δp, Δv); the ego terms filled in."""
    ev = np.zeros((len(events), 13))
    ev[:, :7] = events
    ev[:, 7:10], ev[:, 10:13] = v_ego, goal
    return from_lists([ev], np.array([v_ego], float), np.array([goal], float))


def out_of_coverage():
    """Twelve drones packed within a metre, all rushing at 30 m/s: nothing like any stored scene."""
    rng = np.random.default_rng(0)
    rows = np.zeros((12, 7))
    rows[:, 1:4] = rng.normal(0.0, 0.4, (12, 3)) + [0.6, 0, 0]
    rows[:, 4:7] = [-30.0, 0, 0]
    return scene(rows, goal=(-80.0, 250.0, 40.0))


def bank_scenes(tiny_dataset, n=None):
    idx = np.nonzero(tiny_dataset.counts > 0)[0]
    return tiny_dataset.observations(idx if n is None else idx[:n])


def latent_only(ckpt):
    """The checkpoint with the feature-range check switched off (confidence from latents alone)."""
    return replace(ckpt, calibration=replace(ckpt.calibration, feature_low=None, feature_high=None))


def test_the_fallback_fires_out_of_coverage_and_flies_the_teacher(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    obs = out_of_coverage()
    # 30 m/s: beyond any stored relative velocity, so out of range ...
    assert not ckpt.calibration.in_range(obs)[0]
    _, tr = ERAController(ckpt).act_with_trace(obs)
    assert tr[0]["coverage_fallback_reason"] == "out-of-range" and tr[0]["confidence"] == 0.0
    # ... and, judged by its latent alone, far from every entry: low confidence
    ckpt = latent_only(ckpt)
    ctrl = ERAController(ckpt)
    ctrl.reset(0, 1)
    cmd, traces = ctrl.act_with_trace(obs)
    t = traces[0]
    assert t["confidence"] < ckpt.calibration.threshold and t["coverage_fallback_reason"] == "low-confidence"
    assert t["coverage_fallback_command"] in ("vpf", "brake") and not any(c["used"] for c in t["candidates"])
    expected, brake = fallback_commands(obs, ckpt.era, coverage_teacher(ckpt.era))
    np.testing.assert_allclose(cmd, expected)
    np.testing.assert_allclose(t["residual"], (expected - np.array(t["nominal"]))[0])
    assert (t["coverage_fallback_command"] == "brake") == bool(brake[0])
    s = ctrl.stats()
    assert s["coverage_fallbacks"] == s["engaged_coverage_fallbacks"] == s["engaged_decisions"] == 1
    assert used_entries(ctrl.last_decision, 0).size == 0  # nothing retrieved shaped the decision
    json.dumps(traces)
    # switched off, the very same scene flies the retrieved action, still with its confidence
    off = ERAController(ckpt, confidence_fallback=False)
    off.reset(0, 1)
    cmd_off, t_off = off.act_with_trace(obs)
    assert t_off[0]["coverage_fallback_reason"] is None and t_off[0]["confidence"] == pytest.approx(t["confidence"])
    assert any(c["used"] for c in t_off[0]["candidates"])


def test_the_fallback_never_fires_on_a_bank_entrys_own_scene(tiny_checkpoint, tiny_dataset):
    _, ckpt, _ = tiny_checkpoint
    obs = bank_scenes(tiny_dataset)
    assert obs.batch_size == len(ckpt.bank)
    dec = decide(ckpt, ckpt.era, obs, teacher=coverage_teacher(ckpt.era))
    assert len(dec.rows) == len(ckpt.bank)
    np.testing.assert_allclose(dec.distances[:, 0], 0.0, atol=1e-6)  # its own entry is the nearest
    assert not dec.coverage_fallback.any()
    assert dec.confidence.min() >= ckpt.calibration.threshold


def test_a_flight_under_the_ground_is_out_of_range_and_the_teacher_climbs(tiny_checkpoint, tiny_dataset):
    from era.retrieval.calibration import event_ranges

    _, ckpt, _ = tiny_checkpoint
    cal = ckpt.calibration
    low, high = event_ranges(tiny_dataset.events)
    np.testing.assert_array_equal(cal.feature_low, low)
    np.testing.assert_array_equal(cal.feature_high, high)
    assert cal.in_range(bank_scenes(tiny_dataset)).all()  # every stored scene is inside its own ranges
    assert np.isinf(low[4]).all() and (low[3, 3] <= high[3, 3] < 0)  # no ceiling stored; the ground always below
    # 1 m under the ground, sinking: the ground event is above the ego, which no stored scene had
    under = scene([[3, 0, 0, 1.0, -3.0, 0, 1.0]], v_ego=(3.0, 0, -1.0), goal=(20.0, 0, 5.0))
    dec = decide(ckpt, ckpt.era, under, teacher=coverage_teacher(ckpt.era))
    assert dec.confidence[0] == 0 and dec.coverage_fallback_reason[0] == 3 and dec.command[0, 2] > 0  # the VPF lifts it
    np.testing.assert_allclose(dec.command, fallback_commands(under, ckpt.era, coverage_teacher(ckpt.era))[0])


def test_calibration_is_the_held_out_quantile_and_repeats(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    cal = ckpt.calibration
    cfg = ckpt.era
    assert cal.bank_size == len(ckpt.bank) and cal.quantile == cfg.confidence_quantile
    assert cal.threshold == pytest.approx(np.quantile(cal.heldout_confidence, cfg.confidence_quantile))
    assert np.all(np.diff(cal.nn_distances) >= 0) and np.all(np.diff(cal.heldout_confidence) >= 0)
    c = cal.coverage(np.array([0.0, np.median(cal.nn_distances), cal.nn_distances[-1] * 2, np.inf]))
    assert c[0] == 1.0 and 0.4 <= c[1] <= 0.6 and c[2] == 0.0 and c[3] == 0.0
    again = calibrate(ckpt.bank, ckpt.dynamics, ckpt.tau, cfg, cal.seed, (cal.feature_low, cal.feature_high))
    np.testing.assert_array_equal(again.nn_distances, cal.nn_distances)
    np.testing.assert_array_equal(again.feature_high, cal.feature_high)
    assert again.threshold == cal.threshold and again.fingerprint == cal.fingerprint
    # held-out neighbours come from other flights only
    rows = np.arange(0, len(ckpt.bank), 97)
    d, idx = heldout_neighbours(ckpt.bank, rows, cfg.k)
    g = ckpt.bank.source.astype(np.int64) * (1 << 32) + ckpt.bank.episode
    assert np.all(g[idx[idx >= 0]] != np.repeat(g[rows], cfg.k).reshape(-1, cfg.k)[idx >= 0])
    assert np.all(np.diff(d, axis=1) >= 0)


def test_calibration_is_stored_and_recomputed_when_the_bank_grows(tiny_checkpoint, tmp_path):
    path, ckpt, _ = tiny_checkpoint
    loaded = checkpoint.load(path)
    assert loaded.calibration.threshold == ckpt.calibration.threshold
    np.testing.assert_array_equal(loaded.calibration.feature_low, ckpt.calibration.feature_low)
    assert refreshed(loaded.calibration, loaded.bank, loaded.dynamics, loaded.tau, loaded.era) is loaded.calibration
    n = len(loaded.bank)
    loaded.bank.add(loaded.bank.z[:50] + 0.5, loaded.bank.action[:50], loaded.bank.z_next[:50], 1,
                    np.full(50, 7), np.arange(50))
    assert fingerprint(loaded.bank, loaded.dynamics, loaded.tau, loaded.era) != loaded.calibration.fingerprint
    checkpoint.save(loaded, tmp_path / "grown")
    grown = checkpoint.load(tmp_path / "grown")
    assert grown.calibration.bank_size == n + 50 and grown.calibration.fingerprint == \
        fingerprint(grown.bank, grown.dynamics, grown.tau, grown.era)
    np.testing.assert_array_equal(grown.calibration.feature_high, loaded.calibration.feature_high)  # ranges kept


def test_old_checkpoints_load_without_calibration_or_new_fields(tiny_checkpoint, tmp_path):
    import shutil

    from era.artifacts.io import file_sha256, write_json

    path, _, _ = tiny_checkpoint
    old = tmp_path / "old"
    shutil.copytree(path, old)
    (old / "confidence.npz").unlink()
    cfg = json.loads((old / "config.json").read_text())
    for key in ("reliability_floor", "confidence_fallback", "confidence_quantile", "confidence_samples", "coverage_fallback"):
        cfg["era"].pop(key)
    (old / "config.json").write_text(json.dumps(cfg))
    m = json.loads((old / "manifest.json").read_text())
    files = {k: v for k, v in m["files"].items() if k != "confidence.npz"}
    files["config.json"] = file_sha256(old / "config.json")
    m.pop("sha256", None)
    write_json(old / "manifest.json", {**m, "files": files})
    ck = checkpoint.load(old)
    assert ck.calibration is None and ck.era == ERAConfig(**{**ck.era.__dict__})
    assert ck.era.reliability_floor == ERAConfig().reliability_floor and ck.era.coverage_fallback == CoverageFallbackConfig()
    dec = decide(ck, ck.era, out_of_coverage(), teacher=coverage_teacher(ck.era))
    assert dec.confidence is None and not dec.coverage_fallback.any()  # no calibration: retrieval as before
    ctrl = ERAController(ck)
    ctrl.reset(0, 1)
    assert ctrl.act_with_trace(out_of_coverage())[1][0]["confidence"] is None


def test_reliability_gate(tiny_checkpoint):
    path, _, _ = tiny_checkpoint
    ck = latent_only(checkpoint.load(path))
    obs = out_of_coverage()
    cfg = replace(ck.era, confidence_fallback=False)
    first = decide(ck, cfg, obs, teacher=coverage_teacher(cfg))
    idx = first.indices[0]
    ck.bank.reliability[idx[:2]] = 0.01  # below the 0.05 floor
    gated = decide(ck, cfg, obs, teacher=coverage_teacher(cfg))
    assert gated.gated[0, :2].all() and not gated.gated[0, 2:].any()
    assert np.all(gated.weights[0, :2] == 0) and gated.weights[0, 2:].sum() == pytest.approx(1.0)
    assert not gated.accepted[0, :2].any() and not set(used_entries(gated, 0)) & set(idx[:2].tolist())
    # no floor: the same candidates are back in the softmax
    assert decide(ck, replace(cfg, reliability_floor=0.0), obs, teacher=coverage_teacher(cfg)).gated is None
    # every candidate below the floor: nothing retrieved is used, the fallback flies the teacher
    ck.bank.reliability[idx] = 0.01
    none = decide(ck, cfg, obs, teacher=coverage_teacher(cfg))
    assert none.coverage_fallback_reason[0] == 2 and none.coverage_fallback[0] and not none.accepted[0].any()
    assert not none.forced_nearest[0] and none.chosen[0] == -1
    np.testing.assert_allclose(none.command, fallback_commands(obs, cfg, coverage_teacher(cfg))[0])
    ctrl = ERAController(ck, confidence_fallback=False)
    ctrl.reset(0, 1)
    _, traces = ctrl.act_with_trace(obs)
    assert traces[0]["coverage_fallback_reason"] == "no-reliable-candidate" and all(c["gated"] for c in traces[0]["candidates"])
    assert ctrl.stats()["gated"] == ck.era.k and ctrl.stats()["rejected"] == 0
    with pytest.raises(ConfigError, match="reliability_floor"):
        ERAConfig(reliability_floor=1.5)


def test_unsafe_teacher_commands_brake():
    cfg = ERAConfig()
    # a static obstacle 1.2 m dead ahead of an ego at 4 m/s: holding 4 m/s goes through it, braking
    # (0.8 m to a stop) only grazes it
    obs = scene([[2, 1.2, 0, 0, -4.0, 0, 0]], v_ego=(4.0, 0, 0))
    go = np.array([[4.0, 0, 0]])
    assert predicted_clearance(obs, go, cfg)[0] < 0
    assert predicted_clearance(obs, np.zeros((1, 3)), cfg)[0] > predicted_clearance(obs, go, cfg)[0]
    # the ground: 1 m below, dropping at 3 m/s (held: 1.5 m down in 0.5 s; reversed at 10 m/s²: 0.45 m at most)
    ground = scene([[3, 0, 0, -1.0, 0, 0, 3.0]], v_ego=(0, 0, -3.0))
    assert predicted_clearance(ground, np.array([[0, 0, -3.0]]), cfg)[0] < 0
    assert predicted_clearance(ground, np.array([[0, 0, 3.0]]), cfg)[0] > 0
    # nothing in range: nothing to hit
    empty = from_lists([np.zeros((0, 13))], np.zeros((1, 3)), np.array([[10.0, 0, 0]]))
    assert predicted_clearance(empty, np.zeros((1, 3)), cfg)[0] == np.inf
    # the fallback flies the teacher where it is predicted safe, and brakes where braking is safer
    far = scene([[0, 4.5, 0, 0, 0, 0, 0]])
    cmd, brake = fallback_commands(far, cfg, coverage_teacher(cfg))
    np.testing.assert_allclose(cmd, VPFController(cfg.coverage_fallback.teacher).act(far)) and not brake[0]
    head_on = scene([[0, 1.0, 0, 0, -12.0, 0, 0]], v_ego=(4.0, 0, 0))
    cmd, brake = fallback_commands(head_on, cfg, coverage_teacher(cfg))
    teacher = VPFController(cfg.coverage_fallback.teacher).act(head_on)
    if predicted_clearance(head_on, teacher, cfg)[0] < 0 and \
            predicted_clearance(head_on, np.zeros((1, 3)), cfg)[0] > predicted_clearance(head_on, teacher, cfg)[0]:
        assert brake[0] and np.all(cmd == 0)
    else:
        assert not brake[0] and np.allclose(cmd, teacher)
    with pytest.raises(ConfigError, match="horizon"):
        CoverageFallbackConfig(horizon=0.0)


def test_rows_count_coverage_fallbacks_and_confidence(tiny_checkpoint):
    from era.eval.config import BenchConfig
    from era.eval.protocol import make_episode
    from era.world.rollout import run_episode

    _, ckpt, _ = tiny_checkpoint
    assert {"coverage_fallback_rate", "mean_confidence", "forced_nearest_rate"} <= set(ROW_COLUMNS)
    eps = []
    for i in range(2):
        ctrl = ERAController(ckpt)
        world, seed, kw = make_episode(BenchConfig(max_steps=80), "extreme", i)
        rec = run_episode(world, ctrl, seed, **kw)
        s = ctrl.stats()
        assert s["engaged_decisions"] == int((rec.n_events > 0).sum())
        eps.append(episode_metrics(rec, 0.05, s))
    row = block_row("era", "extreme", eps)
    stats = [e.controller_stats for e in eps]
    assert row["coverage_fallback_rate"] == pytest.approx(
        sum(s["engaged_coverage_fallbacks"] for s in stats) / sum(s["engaged_decisions"] for s in stats))
    assert row["mean_confidence"] == pytest.approx(
        sum(s["confidence_sum"] for s in stats) / sum(s["confidence_decisions"] for s in stats))
    assert 0 <= row["mean_confidence"] <= 1
    vpf = block_row("vpf", "extreme", [episode_metrics(rec, 0.05, {})])
    assert vpf["coverage_fallback_rate"] is None and vpf["mean_confidence"] is None


def test_fidelity_on_held_out_teacher_flights(tiny_checkpoint, tmp_path):
    from era.cli.main import main
    from era.eval.fidelity import measure_fidelity

    path, ckpt, _ = tiny_checkpoint
    r = measure_fidelity(ckpt, ("medium",), episodes=1, max_steps=60, workers=1)
    m = r["blocks"]["medium"]
    assert m["retrieved"]["states"] > 0 and -1 <= m["retrieved"]["mean_cosine"] <= 1
    assert m["retrieved"]["mean_error"] >= 0 and 0 <= m["coverage_fallback_share"] <= 1
    assert sum(q["states"] for q in m["by_confidence_quintile"]) == m["retrieved"]["states"]
    assert main(["fidelity", "--checkpoint", str(path), "--blocks", "medium", "--episodes", "1", "--max-steps", "40",
                 "--workers", "1", "--quiet", "--out", str(tmp_path / "fid")]) == 0
    assert (tmp_path / "fid" / "fidelity.png").is_file()
    assert json.loads((tmp_path / "fid" / "fidelity.json").read_text())["format"] == "era-fidelity"


def test_a_config_written_before_the_coverage_fallbacks_rename_reads_under_its_new_name():
    written = {**to_dict(ERAConfig()), "fallback": to_dict(CoverageFallbackConfig(horizon=0.7))}
    del written["coverage_fallback"]
    assert from_dict(ERAConfig, written).coverage_fallback == CoverageFallbackConfig(horizon=0.7)
