"""The ``era`` command as a user runs it."""

import json
import subprocess
import sys

import pytest

from era.cli.main import main


def era(*args):
    return subprocess.run([sys.executable, "-m", "era.cli", *args], capture_output=True, text=True, timeout=300)


def test_every_command_has_help():
    for cmd in ("dataset", "pretrain", "bench", "explain", "bench-world", "demo", "reproduce"):
        r = era(cmd, "--help")
        assert r.returncode == 0 and "usage: era" in r.stdout


def test_dataset_and_bench_commands(tmp_path):
    ds = tmp_path / "expert.npz"
    assert main(["dataset", "--episodes", "2", "--seed", "1", "--out", str(ds), "--quiet", "--workers", "1"]) == 0
    assert ds.is_file()
    out = tmp_path / "bench"
    assert main(["bench", "--methods", "vpf", "--blocks", "medium", "--episodes", "1", "--max-steps", "100",
                 "--out", str(out), "--quiet", "--workers", "1"]) == 0
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert rows[0]["method"] == "vpf" and rows[0]["block"] == "medium"
    assert (out / "results.csv").is_file() and (out / "results.png").is_file()


@pytest.mark.parametrize("args, message", [
    (["bench", "--methods", "vpf,warp", "--out", "x"], "unknown method 'warp'"),
    (["bench", "--blocks", "nightmare", "--out", "x"], "blocks"),
    (["bench", "--episodes", "0", "--out", "x"], "expected an integer > 0"),
    (["dataset", "--episodes", "-3", "--out", "x"], "expected an integer"),
    (["bench", "--scenario", "/nonexistent.json", "--out", "x"], "no such scenario file"),
    (["reproduce", "--only", "table9", "--out", "x"], "unknown experiment 'table9'"),
])
def test_bad_usage_is_one_line_on_stderr(args, message, tmp_path):
    r = era(*args)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr


def test_truncated_dataset_is_refused_by_loading(tmp_path):
    from era.errors import DataFormatError
    from era.train import dataset

    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 broken")
    with pytest.raises(DataFormatError):
        dataset.load(bad)


def test_pretrain_bench_and_explain_an_era_checkpoint(tmp_path, tiny_dataset):
    from era.train import dataset

    data = tmp_path / "expert.npz"
    dataset.save(tiny_dataset, data)
    ckpt = tmp_path / "ckpt"
    assert main(["pretrain", "--data", str(data), "--out", str(ckpt), "--epochs", "1", "--quiet"]) == 0
    assert (ckpt / "manifest.json").is_file() and (ckpt / "pretrain_losses.png").is_file()
    assert (ckpt / "pretrain_losses.csv").read_text().startswith("epoch,train_loss")
    # several data sets: their pairs together (a DAgger round's corrections beside the covering set)
    from era.retrieval import checkpoint

    both = tmp_path / "both"
    assert main(["pretrain", "--data", f"{data},{data}", "--out", str(both), "--epochs", "1", "--quiet"]) == 0
    assert len(checkpoint.load(both).bank) == 2 * len(checkpoint.load(ckpt).bank)
    out = tmp_path / "bench"
    assert main(["bench", "--methods", "era,era-nocws,vpf", "--checkpoint", str(ckpt), "--blocks", "medium",
                 "--episodes", "1", "--max-steps", "80", "--out", str(out), "--quiet", "--workers", "1"]) == 0
    rows = json.loads((out / "results.json").read_text())["rows"]
    era_row = rows[0]
    assert era_row["method"] == "era" and era_row["refinement_episodes"] == 0 and era_row["bank_size"] > 0
    assert 0 <= era_row["filter_rejection_rate"] <= 1 and rows[2]["filter_rejection_rate"] is None
    exp = tmp_path / "explain"
    assert main(["explain", "--checkpoint", str(ckpt), "--out", str(exp), "--max-steps", "80"]) == 0
    data = json.loads((exp / "explain.json").read_text())
    assert data["steps"] and all("trace" in s for s in data["steps"])
    assert (exp / "explain.png").read_bytes()[:4] == b"\x89PNG"


def test_bad_checkpoint_is_one_line(tmp_path):
    r = era("bench", "--methods", "era", "--checkpoint", str(tmp_path), "--out", str(tmp_path / "o"))
    assert r.returncode != 0 and "not an ERA checkpoint" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_latency_and_scale_commands(tiny_checkpoint, tmp_path):
    path = str(tiny_checkpoint[0])
    assert main(["latency", "--checkpoint", path, "--out", str(tmp_path / "lat"), "--batch", "1,4",
                 "--index", "hnsw", "--iterations", "40", "--warmup", "5"]) == 0  # few calls: every controller is timed
    rep = json.loads((tmp_path / "lat" / "latency.json").read_text())
    assert set(rep["results"]) == {"float32/batch1", "float32/batch4"}
    stages = rep["results"]["float32/batch1"]
    assert set(stages) >= {"validation", "encoder", "knowledge_bank", "stabilizer", "action_fusion", "glue",
                           "instrumented_total", "end_to_end"}
    assert all(0 < s["p50_ms"] <= s["p99_ms"] for s in stages.values())
    assert rep["footprint"]["parameters_mb"] > 0 and rep["threads"] == 1
    # the other controllers on the same scenes, and one figure of them all
    assert set(rep["planner"]) == set(rep["vpf"]) == set(rep["planner_tracked"]) == set(rep["era_tracked"]) == set(
        rep["mppi"]) == {"batch1", "batch4"}
    from era.eval.perf.latency import latency_rows

    assert {name for name, _, _ in latency_rows(rep)} >= {"ERA (as deployed, raw list)", "planner (raw list)", "VPF",
                                                           "ERA (world model)", "planner (world model)",
                                                           "MPPI (world model)"}
    assert (tmp_path / "lat" / "latency.png").stat().st_size > 10_000
    assert main(["scale", "--checkpoint", path, "--out", str(tmp_path / "scale"), "--sizes", "5000",
                 "--index", "exact,hnsw,hnsw-sq8,ivf-pq", "--pq-m", "4", "--rerank-factor", "8",
                 "--quiet"]) == 0  # a synthetic bank larger than the tiny one; compressed codes re-ranked
    rows = json.loads((tmp_path / "scale" / "scale.json").read_text())["rows"]
    assert [r["bank_size"] for r in rows][-1] == 5000
    assert {r["backend"] for r in rows} == {"exact", "hnsw", "hnsw-sq8", "ivf-pq"}
    assert all(0 <= r["recall_at_5"] <= 1 and 0 < r["p50_ms"] <= r["p99_ms"] and r["index_mb"] >= 0 for r in rows)
    assert {r["index"]["rerank_factor"] for r in rows} == {8}
    assert (tmp_path / "scale" / "scale.png").is_file()
    r = era("scale", "--checkpoint", path, "--index", "exact,annoy", "--out", str(tmp_path / "bad"))
    assert r.returncode != 0 and "--index" in r.stderr and "'annoy'" in r.stderr and "Traceback" not in r.stderr


def test_bench_flies_labelled_checkpoints_on_the_same_episodes_and_pairs_them(tiny_checkpoint, tmp_path, capsys):
    path = str(tiny_checkpoint[0])
    out = tmp_path / "bench"
    assert main(["bench", "--methods", "era,vpf", "--checkpoint", f"a={path},b={path}", "--paired", "vpf",
                 "--blocks", "medium", "--episodes", "2", "--max-steps", "60", "--out", str(out), "--quiet",
                 "--workers", "1"]) == 0
    printed = capsys.readouterr().out
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [r["method"] for r in rows] == ["a", "b", "vpf"]
    assert rows[0]["success_rate"] == rows[1]["success_rate"]  # the same checkpoint on the same episodes
    assert "medium: a > vpf on success_rate" in printed and "medium: b < vpf on collision_rate" in printed
    verdicts = [line.rsplit(": ", 1)[1] for line in printed.splitlines() if line.startswith("  medium: ")]
    assert len(verdicts) == 6 and set(verdicts) <= {"holds", "does not hold", "inconclusive"}


@pytest.mark.parametrize("args, message", [
    (["--checkpoint", "a=x,a=y"], "label 'a' given twice"),
    (["--checkpoint", "=x"], "LABEL=DIR"),
    (["--paired", "mpc"], "--paired: 'mpc' is not one of the methods"),
])
def test_bench_labelled_checkpoints_and_paired_refuse_bad_input(args, message, tmp_path):
    r = era("bench", "--methods", "vpf", *args, "--out", str(tmp_path / "o"))
    assert r.returncode != 0 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1
