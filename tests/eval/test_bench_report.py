"""The benchmark's outputs as a reader meets them: the printed table, the CSV, results.png, and
results.json of this version and the previous one."""

import csv
import io

import pytest

from era.artifacts.io import write_json
from era.errors import DataFormatError
from era.eval.config import BenchConfig
from era.eval.metrics import INTERVAL_RATES, ROW_COLUMNS, compare_methods
from era.eval.protocol import MethodSpec, run_methods
from era.eval.report import LEGEND, RESULTS_FORMAT, RESULTS_VERSION, format_table, read_results, write_results
from era.world.config import VPFConfig

#: Two methods on the same seeded episodes: the VPF teacher and one with half its repulsion.
SPECS = [MethodSpec("vpf", "vpf"), MethodSpec("vpf-weak", "vpf", {"vpf_config": VPFConfig(repulsion_gain=7.5)})]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    cfg = BenchConfig(blocks=("medium",), episodes=3, max_steps=120, workers=1)
    result = run_methods(SPECS, cfg, progress=False)
    out = write_results(result, tmp_path_factory.mktemp("bench"), {"config": {"seed": cfg.seed}})
    return cfg, result, out


def test_a_real_bench_row_carries_the_new_columns(tiny):
    cfg, result, out = tiny
    for r in result.rows:
        assert set(ROW_COLUMNS) <= set(r)
        assert r["block"] == "medium" and r["n_episodes"] == 3 and r["refinement_episodes"] is None
        for k in INTERVAL_RATES:
            ci = r[f"{k}_ci95"]
            top = 1.0 if k.endswith("_rate") else float(max(r["avg_steps"], 1))  # a share, or steps per flight
            assert ci is None or (len(ci) == 2 and 0.0 <= ci[0] <= ci[1] <= top), (k, ci)
        assert 0.0 <= r["crash_free_rate"] <= 1.0 and 0.0 <= r["deadlock_rate"] <= 1.0
        assert r["min_clearance_p5"] <= r["min_clearance_median"]
    for e in result.episodes:
        assert e["block"] == "medium" and "difficulty" not in e
        assert {"engaged_steps", "safe_steps", "warning_steps", "collision_steps", "reached", "min_clearance",
                "final_distance", "steps", "index"} <= set(e)
    # the rows' intervals are reproducible from the file: same seed, same interval
    again = run_methods(SPECS, cfg, progress=False)
    assert [r["success_rate_ci95"] for r in again.rows] == [r["success_rate_ci95"] for r in result.rows]
    data = read_results(out / "results.json")
    assert data["version"] == RESULTS_VERSION == 4
    cmp = compare_methods(data["episodes"], "medium", "vpf", "vpf-weak", "success_rate", ">", cfg)
    assert cmp.verdict in ("holds", "does not hold", "inconclusive") and cmp.episodes == 3


def test_the_table_says_what_it_pools(tiny):
    _, result, _ = tiny
    text = format_table(result.rows)
    lines = text.strip().splitlines()
    assert lines[0] == "== medium ==" and lines[-1] == LEGEND
    assert "Success = share of engaged steps with neither warning nor collision" in LEGEND and "95 %" in LEGEND
    header = lines[2].split()
    assert header[:3] == ["Method", "RefEpisodes", "N"] and "Episodes" not in header
    assert "CrashFree" in text and "Deadlock" in text and "MinClear" in text
    vpf = next(line for line in lines[4:] if line.startswith("vpf"))
    assert vpf.split()[1:3] == ["-", "3"]
    r = result.rows[0]
    ci = r["success_rate_ci95"]
    assert (f"{r['success_rate']:.4f} [{ci[0]:.4f}, {ci[1]:.4f}]" if ci else f"{r['success_rate']:.4f} [-]") in vpf


def test_csv_and_figure(tiny):
    _, result, out = tiny
    rows = list(csv.DictReader(io.StringIO((out / "results.csv").read_text())))
    assert list(rows[0]) == list(ROW_COLUMNS)
    assert rows[0]["block"] == "medium" and rows[0]["n_episodes"] == "3" and rows[0]["refinement_episodes"] == ""
    ci = result.rows[0]["goal_reach_rate_ci95"]
    assert rows[0]["goal_reach_rate_ci95"] == ("" if ci is None else f"{ci[0]:.4f};{ci[1]:.4f}")
    assert (out / "results.png").read_bytes()[:4] == b"\x89PNG"


def _v2_file(path):
    row = {"method": "era@ep100", "episodes": 100, "difficulty": "extreme", "success_rate": 0.9, "collision_rate": 0.0,
           "warning_rate": 0.1, "goal_reach_rate": 1.0, "avg_steps": 500.0, "avg_final_distance": 0.4,
           "reaction_time_ms": 1.2, "bank_size": 3000, "n_episodes": 2, "engaged_steps": 20, "filter_rejection_rate": None}
    ep = {"seed": 1, "steps": 500, "reached": True, "final_distance": 0.4, "engaged_steps": 10, "safe_steps": 9,
          "warning_steps": 1, "collision_steps": 0, "min_clearance": 0.7, "reaction_time_ms": 1.2,
          "goal_projection_efficiency": 0.9, "excess_path_ratio": 0.1, "mean_jerk": 3.0, "mean_abs_curvature": 0.1,
          "controller_stats": {}}
    episodes = [{"method": m, "difficulty": "extreme", "index": i, **ep} for m in ("era@ep100", "vpf") for i in (0, 1)]
    write_json(path, {"format": RESULTS_FORMAT, "version": 2, "meta": {}, "files": {}, "rows": [row],
                      "episodes": episodes})


def test_version_2_results_are_read_in_the_new_shape(tmp_path):
    _v2_file(tmp_path / "results.json")
    data = read_results(tmp_path / "results.json")
    (row,) = data["rows"]
    assert row["block"] == "extreme" and row["refinement_episodes"] == 100 and row["success_rate"] == 0.9
    assert "difficulty" not in row and "episodes" not in row
    assert row["success_rate_ci95"] is None and row["crash_free_rate"] is None and set(ROW_COLUMNS) <= set(row)
    assert all(e["block"] == "extreme" and "difficulty" not in e for e in data["episodes"])
    assert "== extreme ==" in format_table(data["rows"])
    assert compare_methods(data["episodes"], "extreme", "era@ep100", "vpf").verdict == "inconclusive"


def test_version_3_results_name_the_forced_nearest_share_as_it_is_named_now(tmp_path):
    row = {"method": "era", "block": "medium", "success_rate": 0.9, "fallback_rate": 0.02}
    write_json(tmp_path / "v3.json", {"format": RESULTS_FORMAT, "version": 3, "meta": {}, "files": {}, "rows": [row],
                                      "episodes": []})
    data = read_results(tmp_path / "v3.json")
    assert data["rows"] == [{"method": "era", "block": "medium", "success_rate": 0.9, "forced_nearest_rate": 0.02}]
    assert data["version"] == 4 and data["upgraded_from"] == 3


def test_other_versions_and_edited_files_are_refused(tmp_path):
    write_json(tmp_path / "v9.json", {"format": RESULTS_FORMAT, "version": 9, "rows": [], "episodes": []})
    with pytest.raises(DataFormatError, match="version 9"):
        read_results(tmp_path / "v9.json")
    _v2_file(tmp_path / "v2.json")
    text = (tmp_path / "v2.json").read_text().replace('"success_rate": 0.9', '"success_rate": 0.99')
    (tmp_path / "v2.json").write_text(text)
    with pytest.raises(DataFormatError, match="hash"):
        read_results(tmp_path / "v2.json")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(DataFormatError, match="unreadable"):
        read_results(tmp_path / "junk.json")
