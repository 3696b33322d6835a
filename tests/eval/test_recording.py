"""Flight recordings: every step of an episode, the decision trace, and the stored scenes behind it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from era.artifacts.io import save_arrays
from era.cli.main import main
from era.controllers.failsafe import Failsafe
from era.controllers.registry import make_controller
from era.errors import DataFormatError, InputError
from era.eval.config import BenchConfig
from era.eval.protocol import make_episode
from era.eval.recording import COLUMNS, Recording, from_record, record_episode
from era.retrieval.bank import SOURCE_ONLINE
from era.retrieval.scenes import SceneStore
from era.world.rollout import run_episode

CFG = BenchConfig(max_steps=150)


def _record(ckpt_path, method="era", wrap=False, index=0, **options):
    ctrl = make_controller(method, checkpoint=str(ckpt_path), **options)
    if wrap:
        ctrl = Failsafe(ctrl)
    world, seed, kwargs = make_episode(CFG, "medium", index)
    return record_episode(world, ctrl, seed, {"method": method, "label": method, "block": "medium", "index": index},
                          **kwargs)


@pytest.fixture(scope="module")
def era_recording(tiny_checkpoint):
    return _record(tiny_checkpoint[0])


@pytest.fixture(scope="module")
def era_cv_recording(tiny_checkpoint):
    """ERA whose check forecasts the raw list: no world model, so no belief columns."""
    return _record(tiny_checkpoint[0], forecast="cv")


def test_an_era_recording_holds_every_column_and_round_trips(era_recording, tmp_path):
    rec, r = era_recording
    path = r.save(tmp_path / "era.npz")
    back = Recording.load(path)
    assert set(COLUMNS) <= set(back.arrays)
    a, T = back.arrays, rec.steps
    assert back.steps == T and back.k == 5 and back.meta["seed"] == rec.seed and back.meta["method"] == "era"
    assert a["ego_pos"].shape == (T + 1, 3) and a["intr_pos"].shape == (T + 1, 25, 3)
    assert a["intr_type"].shape == a["active"].shape == a["intr_radius"].shape == (T + 1, 25)
    np.testing.assert_allclose(a["ego_pos"], rec.positions, atol=1e-5)
    np.testing.assert_allclose(a["command"], rec.commands, atol=1e-6)
    np.testing.assert_array_equal(a["outcome"], rec.outcome)
    # intruders: their true radius by type; inactive slots hold nothing
    radius = np.array([0.30, 0.15, 0.30], np.float32)
    live = a["active"]
    assert live.any() and np.allclose(a["intr_radius"][live], radius[a["intr_type"][live]])
    # the event lists the controller saw
    assert a["event_offsets"][-1] == len(a["events"]) == sum(int(o.mask.sum()) for o in rec.observations)
    for name, value in back.arrays.items():
        np.testing.assert_array_equal(value, r.arrays[name], err_msg=name)


def test_weights_after_the_filter_sum_to_one_and_make_the_residual(era_recording):
    _, r = era_recording
    a = r.arrays
    ret = a["retrieved"] & ~a["coverage_fallback"]  # the coverage fallback uses no retrieved entry
    assert ret.any()
    assert np.all(a["cand_used_weight"][a["coverage_fallback"]] == 0)
    w = a["cand_used_weight"][ret]
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-5)
    assert np.all(w[~a["cand_used"][ret]] == 0)
    assert np.all(a["cand_accepted"][a["cand_used"]])  # only accepted candidates are used
    fused = np.einsum("tk,tkd->td", a["cand_used_weight"], a["cand_action"])
    np.testing.assert_allclose(fused[ret], a["residual"][ret], atol=1e-5)
    # the used candidates are the chosen cluster's accepted members (the nearest alone when forced)
    for t in np.flatnonzero(ret):
        used = a["cand_used"][t]
        if a["forced_nearest"][t]:
            assert used.tolist() == [True] + [False] * (r.k - 1)
        elif a["chosen_cluster"][t] >= 0:
            assert np.array_equal(used, a["cand_accepted"][t] & (a["cand_cluster"][t] == a["chosen_cluster"][t]))
    conf = a["confidence"]  # ERA reports a confidence for every retrieving decision, NaN elsewhere
    assert np.isnan(conf[~a["retrieved"]]).all()
    finite = conf[a["retrieved"] & np.isfinite(conf)]
    assert finite.size and ((0 <= finite) & (finite <= 1)).all()
    assert (a["failsafe"] == -1).all()


def test_stored_scenes_are_the_expert_event_lists_behind_the_entries(era_recording, tiny_dataset):
    _, r = era_recording
    a = r.arrays
    assert len(a["scene_found"]) and a["scene_found"].all()  # an ERA-0 bank: every entry is an expert pair
    ds = tiny_dataset
    for i in range(min(len(a["scene_found"]), 20)):
        pair = np.flatnonzero((ds.episode == a["scene_episode"][i]) & (ds.step == a["scene_step"][i]))
        assert len(pair) == 1
        ev = ds.events[ds.offsets[pair[0]] : ds.offsets[pair[0] + 1]]
        want = np.concatenate([ev[:, :1], ev[:, 1:4], ev[:, 4:7]], axis=1).astype(np.float32)
        np.testing.assert_array_equal(r.scene(i), want)
    rows = a["cand_scene"][a["cand_index"] >= 0]
    assert (rows >= 0).all()
    keys = np.stack([a["scene_episode"][rows], a["scene_step"][rows]], 1)
    np.testing.assert_array_equal(keys, np.stack([a["cand_episode"], a["cand_step"]], -1)[a["cand_index"] >= 0])


def test_a_verified_recording_says_why_each_entry_was_passed_over(tiny_checkpoint, tmp_path):
    from era.eval.recording import VERIFY_COLUMNS

    rec, r = _record(tiny_checkpoint[0], method="era-verified")
    a = Recording.load(r.save(tmp_path / "v.npz")).arrays
    assert {col for col, _, _ in VERIFY_COLUMNS.values()} | {"verify_flown", "verify_unsafe"} <= set(a)
    checked = a["cand_verified"]
    assert checked.any() and not (checked & (a["cand_index"] < 0)).any()
    # an entry flew only where the check flew an entry, and at most one per step
    assert (a["cand_flown"].sum(axis=1) <= (a["verify_flown"] == 1)).all()
    # every candidate checked and not flown carries its forecast; a contact, its time, range and body
    hit = checked & np.isfinite(a["cand_contact_s"])
    assert np.isfinite(a["cand_clearance"][checked]).all()
    assert (a["cand_contact_code"][hit] > -3).all() and np.isfinite(a["cand_contact_range"][hit]).all()
    assert (a["cand_contact_code"][checked & ~hit] == -3).all()
    for t, tr in enumerate(rec.traces):  # the same words as the trace
        for j, c in enumerate(tr.get("candidates") or []):
            text = c.get("passed_over") or ""
            assert text.startswith("contact with") == bool(hit[t, j] and not a["cand_flown"][t, j])
    # an unverified recording has none of these columns
    assert "cand_verified" not in _record(tiny_checkpoint[0])[1].arrays


def test_a_baseline_recording_has_no_candidates_and_decomposes_its_command(tiny_checkpoint):
    rec, r = _record(tiny_checkpoint[0], "vpf")
    a = r.arrays
    assert r.k == 0 and a["cand_index"].shape == (rec.steps, 0) and not a["retrieved"].any()
    np.testing.assert_allclose(a["nominal"] + a["residual"], a["command"], atol=1e-5)
    assert r.meta["residual"] != "controller"


def test_a_failsafe_wrapped_controller_records_its_inner_trace(tiny_checkpoint, era_recording):
    _, r = _record(tiny_checkpoint[0], wrap=True)
    for name in ("ego_pos", "command", "cand_index", "cand_used_weight"):
        np.testing.assert_array_equal(r.arrays[name], era_recording[1].arrays[name], err_msg=name)
    assert r.arrays["scene_found"].all()


def test_recording_changes_nothing_of_the_flight(tiny_checkpoint, era_recording):
    rec, _ = era_recording
    ctrl = make_controller("era", checkpoint=str(tiny_checkpoint[0]))
    world, seed, kwargs = make_episode(CFG, "medium", 0)
    plain = run_episode(world, ctrl, seed, **kwargs)
    assert plain.world is None and not plain.traces and not plain.observations
    for name in ("positions", "velocities", "commands", "min_surface", "outcome", "n_events"):
        np.testing.assert_array_equal(getattr(plain, name), getattr(rec, name), err_msg=name)
    with pytest.raises(InputError, match="record"):
        from era.world.config import WorldConfig

        from_record(plain, WorldConfig())


def test_a_version_1_recording_loads_with_its_fallback_column_named_forced_nearest(era_recording, tmp_path):
    from era.eval.recording import KIND

    _, r = era_recording
    old = {("fallback" if k == "forced_nearest" else k): v for k, v in r.arrays.items()}
    save_arrays(tmp_path / "v1.npz", KIND, 1, old, r.meta, compress=True)
    back = Recording.load(tmp_path / "v1.npz").arrays
    np.testing.assert_array_equal(back["forced_nearest"], r.arrays["forced_nearest"])
    assert "fallback" not in back


def test_a_version_2_recording_loads_as_it_is(era_cv_recording, tmp_path):
    """Version 2 (before the belief columns) is today's recording of a controller without a world model."""
    from era.eval.recording import KIND

    _, r = era_cv_recording
    assert not r.has_beliefs
    save_arrays(tmp_path / "v2.npz", KIND, 2, r.arrays, r.meta, compress=True)
    back = Recording.load(tmp_path / "v2.npz")
    assert set(back.arrays) == set(r.arrays) and not back.has_beliefs and back.beliefs_at(0) == []
    for name, value in back.arrays.items():
        np.testing.assert_array_equal(value, r.arrays[name], err_msg=name)


def _tracked(forecast="tracked"):
    """A short episode of the planner with (``tracked``) or without (``cv``) a world model, recorded."""
    world, seed, kwargs = make_episode(BenchConfig(seed=8191, max_steps=120), "medium", 0)
    return record_episode(world, make_controller("planner", forecast=forecast), seed,
                          {"method": "planner", "label": "planner" if forecast == "tracked" else f"planner:{forecast}"},
                          **kwargs)


@pytest.fixture(scope="module")
def tracked_recording():
    return _tracked()


def test_a_tracked_recording_keeps_what_the_world_model_believed(tracked_recording, tmp_path):
    from era.eval.recording import BELIEF_COLUMNS
    from era.forecast.world_model import PATH_TIMES

    rec, r = tracked_recording
    back = Recording.load(r.save(tmp_path / "tracked.npz"))
    assert back.has_beliefs and set(BELIEF_COLUMNS) <= set(back.arrays)
    a, T, P = back.arrays, rec.steps, len(PATH_TIMES)
    B = sum(len(tr["world_model"]) for tr in rec.traces)
    assert B and a["belief_offsets"].shape == (T + 1,) and a["belief_offsets"][-1] == B
    assert a["belief_path"].shape == (B, P, 3) and a["belief_path_radius"].shape == (B, P)
    assert back.meta["belief_times"] == PATH_TIMES.tolist() and back.meta["belief_models"] == ["cv", "sway", "turn", "pursuit"]
    for t in (0, T // 2, T - 1):  # each step's bodies read back as its trace kept them (float32)
        got, want = back.beliefs_at(t), rec.traces[t]["world_model"]
        assert [(w["type"], w["track"], w["coasting"], w["model"]) for w in got] == \
               [(w["type"], w["track"], w["coasting"], w["model"]) for w in want]
        for g, w in zip(got, want):
            for key in ("rel_pos", "rel_vel", "radius", "growth", "path", "path_radius", "sway_hz", "sway_amplitude"):
                if key in w:
                    np.testing.assert_allclose(g[key], w[key], atol=1e-5, err_msg=key)
    for name, value in back.arrays.items():
        np.testing.assert_array_equal(value, r.arrays[name], err_msg=name)


def test_a_believed_body_is_matched_to_the_slot_it_saw_and_its_true_path(tracked_recording):
    _, r = tracked_recording
    a = r.arrays
    slots = r.believed_slots()
    seen = ~a["belief_coasting"]
    assert seen.any() and (slots[seen] >= 0).all()  # every body seen this step is a world slot ...
    t = np.repeat(np.arange(r.steps), np.diff(a["belief_offsets"]))
    where = a["ego_pos"][t] + a["belief_rel_pos"]
    np.testing.assert_allclose(where[seen], a["intr_pos"][t[seen], slots[seen]], atol=0.01)  # ... where it is
    assert (a["intr_type"][t[seen], slots[seen]] == a["belief_type"][seen]).all()
    # the true path: up to the 1.5 s horizon (30 steps), cut by the episode's end; a straight drone's
    # forecast 0.25 s ahead (5 steps) is where it then was
    steps = r.true_path_steps(slots)
    assert steps.max() == 30 and (steps[slots < 0] == 0).all() and (t + steps <= r.steps).all()
    cv = seen & (a["belief_model"] == 0) & (a["belief_type"] == 0) & (steps >= 5)
    ahead = a["ego_pos"][t[cv]] + a["belief_path"][cv, 0]
    assert np.median(np.linalg.norm(ahead - a["intr_pos"][t[cv] + 5, slots[cv]], axis=1)) < 0.05


def test_a_recording_without_a_world_model_has_no_belief_columns(era_cv_recording):
    _, planner = _tracked("cv")
    for r in (planner, era_cv_recording[1]):
        assert not r.has_beliefs and not any(name.startswith("belief") for name in r.arrays)
        assert "belief_times" not in r.meta


def test_belief_columns_that_do_not_fit_are_refused_naming_the_column(tracked_recording, tmp_path):
    from era.eval.recording import KIND, VERSION, belief_columns

    _, r = tracked_recording
    for drop, edit, word in (("belief_path", {}, "belief_path"),
                             (None, {"belief_offsets": r.arrays["belief_offsets"][:-1]}, "belief_offsets"),
                             (None, {"belief_radius": r.arrays["belief_radius"][:3]}, "belief_radius")):
        arrays = {**{k: v for k, v in r.arrays.items() if k != drop}, **edit}
        save_arrays(tmp_path / "bad.npz", KIND, VERSION, arrays, r.meta, compress=True)
        with pytest.raises(DataFormatError, match=word):
            Recording.load(tmp_path / "bad.npz")
    body = r.beliefs_at(r.steps // 2)[0]
    with pytest.raises(InputError, match="model 'spin'"):
        belief_columns([{"world_model": [{**body, "model": "spin"}]}])


def _inside_deflated_arrays(path, data: bytes) -> list[int]:
    """The middle byte of three arrays' deflated data (a zip's local headers carry fields no reader checks)."""
    import zipfile

    with zipfile.ZipFile(path) as z:
        infos = sorted(z.infolist(), key=lambda i: i.header_offset)
    out = []
    for i in (infos[len(infos) // 3], infos[len(infos) // 2], infos[-2]):
        name_len, extra_len = np.frombuffer(data[i.header_offset + 26: i.header_offset + 30], "<u2")
        out.append(i.header_offset + 30 + int(name_len) + int(extra_len) + i.compress_size // 2)
    return out


def test_a_corrupt_or_foreign_file_is_refused(era_recording, tmp_path):
    _, r = era_recording
    good = r.save(tmp_path / "r.npz")
    data = good.read_bytes()
    bad = tmp_path / "bad.npz"
    for at in _inside_deflated_arrays(good, data):
        blob = bytearray(data)
        blob[at] ^= 0xFF
        bad.write_bytes(bytes(blob))
        with pytest.raises(DataFormatError):
            Recording.load(bad)
    other = save_arrays(tmp_path / "other.npz", "expert-dataset", 1, {"x": np.zeros(3)})
    with pytest.raises(DataFormatError, match="era-recording"):
        Recording.load(other)
    with pytest.raises(DataFormatError, match="no such file"):
        Recording.load(tmp_path / "missing.npz")


def test_size_per_thousand_steps(era_recording, era_cv_recording, tmp_path):
    """ERA's decision trace, and its world model's belief on top."""
    for (_, r), bound in ((era_cv_recording, 0.8e6), (era_recording, 1.2e6)):
        size = r.save(tmp_path / "r.npz").stat().st_size
        per_1000 = size / r.steps * 1000
        print(f"recording ({r.meta['label']}): {r.steps} steps, {size} bytes, {per_1000 / 1e6:.2f} MB per 1,000 steps")
        assert per_1000 < bound


def test_bench_record_writes_every_episode_and_the_same_results(tiny_checkpoint, tmp_path, capsys):
    args = ["bench", "--methods", "era,vpf", "--checkpoint", str(tiny_checkpoint[0]), "--blocks", "medium",
            "--episodes", "2", "--max-steps", "60", "--workers", "1", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "plain")]) == 0
    assert main([*args, "--record", "--out", str(tmp_path / "rec")]) == 0
    assert "MB per 1,000 steps" in capsys.readouterr().out
    files = sorted(p.name for p in (tmp_path / "rec" / "recordings").iterdir())
    assert files == ["era_medium_000.npz", "era_medium_001.npz", "vpf_medium_000.npz", "vpf_medium_001.npz"]
    r = Recording.load(tmp_path / "rec" / "recordings" / "era_medium_001.npz")
    assert (r.meta["method"], r.meta["block"], r.meta["index"]) == ("era", "medium", 1)
    eps = [json.loads((tmp_path / d / "results.json").read_text())["episodes"] for d in ("plain", "rec")]
    timed = ("reaction_time_ms", "decision", "latency", "wall")
    drop = lambda e: {k: v for k, v in e.items() if not any(w in k for w in timed)}  # noqa: E731
    assert [drop(e) for e in eps[0]] == [drop(e) for e in eps[1]]


def test_online_scenes_come_from_the_refinement_log(tiny_checkpoint, tmp_path):
    from era.train.refine.config import RefineConfig
    from era.train.refine.run import refine

    run = tmp_path / "run"
    refine(tiny_checkpoint[0], RefineConfig(episodes=1, save_every=1, max_steps=120, seed=3), run, progress=False)
    from era.retrieval.checkpoint import load

    ckpt = load(run / "ep001")
    assert (run / "ep001" / "scenes.npz").is_file() and len(ckpt.scenes) == len(tiny_checkpoint[1].scenes)
    online = np.flatnonzero(ckpt.bank.source == SOURCE_ONLINE)
    if not len(online):
        pytest.skip("this refinement episode appended no online entry")
    from era.artifacts.translog import TransitionLog

    with TransitionLog(run / "transitions.sqlite") as log:
        events = log.transitions(0)["events"]
    for i in online[:5]:
        p = ckpt.bank.provenance(int(i))
        scene = ckpt.scenes.scene(SOURCE_ONLINE, p.episode, p.step)
        ev = events[p.step]
        np.testing.assert_array_equal(scene["events"], np.concatenate([ev[:, :1], ev[:, 1:7]], axis=1))
    moved = SceneStore.attach(tmp_path / "elsewhere")  # a checkpoint without its run's log
    assert moved.scene(SOURCE_ONLINE, 0, 0) is None and moved.scene(0, 0, 0) is None
