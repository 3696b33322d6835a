"""``era latency`` times ERAController.act, stage by stage inside the same calls (no timed assertions)."""

import numpy as np

from era.controllers.era import ERAController
from era.eval.perf.latency import STAGES, act_table, stage_timers
from era.world.probe import engaged_observations


def test_stage_timers_wrap_the_policy_stages_and_restore_them(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    before = {(module, n): getattr(module, n) for fns in STAGES.values() for module, n in fns}
    acc = dict.fromkeys(STAGES, 0.0)
    obs = engaged_observations(2)
    compiled, definition = ERAController(ckpt, compiled=True), ERAController(ckpt, compiled=False)
    with stage_timers(acc):
        with_timers = compiled.act(obs)  # the compiled pass: one stage
        assert acc["retrieval"] > 0 and acc["encoder"] == 0
        definition.act(obs)  # the NumPy stages, one by one
    assert all(acc[s] > 0 for s in ("validation", "encoder", "knowledge_bank", "stabilizer", "action_fusion"))
    assert {(module, n): getattr(module, n) for module, n in before} == before
    np.testing.assert_array_equal(with_timers, ERAController(ckpt, compiled=True).act(obs))  # timers change nothing


def test_the_stages_and_the_glue_sum_to_the_instrumented_call(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    table = act_table(ckpt, engaged_observations(1), warmup=2, iters=20)
    parts = [s for s in (*STAGES, "glue") if s in table]
    assert abs(sum(table[s]["mean_ms"] for s in parts) - table["instrumented_total"]["mean_ms"]) < 1e-9
    assert all(0 <= t["p50_ms"] <= t["p99_ms"] for k, t in table.items() if k != "glue")


def test_latency_cycles_through_consecutive_mid_flight_scenes_each_trimmed_to_its_own_events(tiny_checkpoint):
    """The scenes are a flight's steps from mid-flight on: as many events as a flying controller sees."""
    from era.eval.perf.latency import flight_scenes

    _, ckpt, _ = tiny_checkpoint
    scenes = flight_scenes(2, 8)
    assert len(scenes) == 8 and all(s.batch_size == 2 and s.mask.any(axis=1).all() for s in scenes)
    assert all(s.mask.sum(axis=1).max() == s.mask.shape[1] for s in scenes)  # trimmed to the longest row
    assert len({s.events.tobytes() for s in scenes}) == 8  # no two alike: caches are as cold as in flight
    assert np.mean([s.mask.sum(axis=1).mean() for s in scenes]) > 6  # mid-flight lists are long
    table = act_table(ckpt, scenes, warmup=2, iters=16)
    assert table["end_to_end"]["p50_ms"] > 0 and "retrieval" in table and "encoder" not in table  # the compiled pass


def test_the_verified_decision_is_timed_apart_where_its_check_runs_the_wide_search(tiny_checkpoint):
    from era.eval.perf.latency import by_search, flight_scenes
    from era.forecast.config import WorldModelConfig

    _, ckpt, _ = tiny_checkpoint
    split = by_search(ERAController(ckpt, verify=True, world_model=WorldModelConfig()), flight_scenes(1, 8), 2, 16)
    assert 0.0 <= split["searched"] <= 1.0
    sides = [split[k] for k in ("no_search", "search") if split[k] is not None]
    assert sides and all(0 < t["p50_ms"] <= t["p99_ms"] for t in sides)
    assert (split["search"] is None) == (split["searched"] == 0.0)
