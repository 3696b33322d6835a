"""``era robustness``: methods x blocks x conditions, pooled intervals, the CWS diagnosis, the files."""

import json

import pytest

from era.cli.main import main
from era.config import ConfigError
from era.errors import DataFormatError
from era.eval.config import RobustnessConfig
from era.eval.protocol import MethodSpec
from era.eval.robustness import (
    condition_config,
    cws_diagnosis,
    default_methods,
    read_robustness,
    run_robustness,
    write_robustness,
)
from era.reproduce.config import reproduce_profile
from era.reproduce.layout import Layout
from era.reproduce.report import robustness_blocks

TINY = RobustnessConfig(blocks=("fork",), conditions=("clean/point", "degraded/quadrotor"), episodes=2, max_steps=60,
                        workers=1, bootstrap_resamples=200)


def test_conditions_set_perception_and_dynamics():
    b = condition_config(TINY, "degraded/quadrotor")
    assert b.perception == "degraded" and b.world.dynamics == "quadrotor" and b.blocks == ("fork",)
    with pytest.raises(ConfigError, match="conditions"):
        RobustnessConfig(conditions=("foggy/point",))
    with pytest.raises(ConfigError, match="blocks"):
        RobustnessConfig(blocks=("nowhere",))


def test_default_methods_are_every_available_one():
    assert [s.label for s in default_methods(None)] == ["planner", "planner:cv", "mppi", "vpf", "mpc", "oracle"]
    specs = default_methods("CK", {"bc": "M"})
    assert [s.label for s in specs] == ["era", "era:cv", "era-paper", "era-nocws", "planner", "planner:cv", "mppi", "vpf", "bc",
                                        "mpc", "oracle"]
    assert specs[1].options == {"checkpoint": "CK", "forecast": "cv"}
    assert {"manoeuvre", "pursuit", "gust"} <= set(RobustnessConfig().blocks)


def test_every_method_is_read_against_the_planner_episode_by_episode(tmp_path, tiny_checkpoint):
    from dataclasses import replace

    cfg = replace(TINY, blocks=("pursuit",), conditions=("clean/point",))
    specs = [MethodSpec("vpf", "vpf"), MethodSpec("planner", "planner"),
             MethodSpec("era-paper", "era-paper", {"checkpoint": str(tiny_checkpoint[0])})]
    data = run_robustness(specs, cfg, progress=False)
    assert {(p["method"], p["metric"]) for p in data["paired"]} == {
        (m, k) for m in ("vpf", "era-paper") for k in ("success_rate", "collision_steps_per_flight")}
    assert all(p["reference"] == "planner" and p["block"] == "pursuit" for p in data["paired"])
    assert all(p["verdict"] in ("holds", "does not hold", "inconclusive") for p in data["paired"])
    write_robustness(data, tmp_path)
    assert "## Against planner, episode by episode" in (tmp_path / "robustness.md").read_text()
    assert run_robustness(specs[:1], cfg, progress=False)["paired"] == []  # no planner flown: no verdicts


def test_run_and_write(tmp_path, tiny_checkpoint):
    path = str(tiny_checkpoint[0])
    specs = [MethodSpec("vpf", "vpf"), MethodSpec("era", "era", {"checkpoint": path})]
    data = run_robustness(specs, TINY, progress=False, checkpoint=path)
    assert {(r["method"], r["condition"]) for r in data["rows"]} == {
        (m, c) for m in ("vpf", "era") for c in TINY.conditions}
    ref = [p for p in data["pooled"] if p["condition"] == "clean/point"]
    assert all(p["crash_free_change"] == 0.0 for p in ref)
    assert all(p["n_episodes"] == TINY.episodes for p in data["pooled"])
    cws = data["cws"]
    assert cws["episodes_per_block"] == TINY.episodes and cws["all"]["retrievals"] >= cws["all"]["multi_cluster"]
    write_robustness(data, tmp_path)
    for name in ("robustness.json", "robustness.csv", "robustness.md", "robustness.png"):
        assert (tmp_path / name).stat().st_size > 0
    back = read_robustness(tmp_path / "robustness.json")
    assert back["rows"] == json.loads(json.dumps(data["rows"], default=float)) and back["format"] == "era-robustness"

    # the reproduction report's section reads it back (from a run folder's experiments/robustness)
    write_robustness(data, tmp_path / "run" / "experiments" / "robustness")
    blocks = robustness_blocks(Layout(tmp_path / "run"), reproduce_profile("full"))
    table = next(b for b in blocks if b[0] == "table")
    assert {row[0] for row in table[2]} == {"vpf", "era"} and len(table[2]) == len(data["pooled"])

    # a truncated file is refused, never half read
    path = tmp_path / "robustness.json"
    path.write_text(path.read_text()[:-40])
    with pytest.raises(DataFormatError):
        read_robustness(path)


def test_cws_diagnosis_is_deterministic(tiny_checkpoint):
    bench = condition_config(TINY, "clean/point")
    a = cws_diagnosis(str(tiny_checkpoint[0]), bench, ("fork",))
    assert a == cws_diagnosis(str(tiny_checkpoint[0]), bench, ("fork",))


def test_cli(tmp_path):
    out = tmp_path / "rob"
    assert main(["robustness", "--methods", "vpf", "--blocks", "fork", "--conditions", "clean/point,noisy/point",
                 "--episodes", "1", "--max-steps", "40", "--workers", "1", "--out", str(out), "--quiet"]) == 0
    assert (out / "robustness.md").exists()
