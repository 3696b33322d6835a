"""Same seed, same machine, same numbers: every command run twice gives identical metrics and
identical checkpoint hashes (wall-clock fields aside, which are measurements, not results)."""

import csv
import json

import numpy as np
import pytest

from era.cli.main import main
from era.train import dataset

TIMING = {"reaction_time_ms", "wall_s", "decision_ms_p50", "decision_ms_p99", "elapsed_s", "rss_mb", "log_mb", "load_1min"}


def twice(tmp_path, name, args):
    """Run ``era ARGS --out DIR`` into two folders; the two output paths."""
    outs = []
    for i in range(2):
        out = tmp_path / f"{name}{i}"
        assert main([*args, "--out", str(out)]) == 0
        outs.append(out)
    return outs


def strip(obj):
    """JSON data without wall-clock measurements."""
    if isinstance(obj, dict):
        return {k: strip(v) for k, v in obj.items() if k not in TIMING}
    if isinstance(obj, list):
        return [strip(v) for v in obj]
    return obj


def file_hashes(ckpt_dir):
    return json.loads((ckpt_dir / "manifest.json").read_text())["files"]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("det")
    a, b = root / "a.npz", root / "b.npz"
    for p in (a, b):
        assert main(["dataset", "--episodes", "3", "--seed", "4", "--out", str(p), "--quiet", "--workers", "2"]) == 0
    return a, b


@pytest.fixture(scope="module")
def ckpts(data, tmp_path_factory):
    root = tmp_path_factory.mktemp("det-ckpt")
    outs = [root / "c0", root / "c1"]
    for out in outs:
        assert main(["pretrain", "--data", str(data[0]), "--epochs", "2", "--out", str(out), "--quiet"]) == 0
    return outs


def test_dataset(data):
    a, b = (dataset.load(p) for p in data)
    assert len(a) == len(b) > 0
    for name in ("events", "offsets", "action", "teacher_velocity", "ego_position", "episode_seed", "episode_kept"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_pretrain_gives_identical_checkpoint_files(ckpts):
    assert file_hashes(ckpts[0]) == file_hashes(ckpts[1])


def test_refine_gives_identical_checkpoints_and_logs(ckpts, tmp_path):
    runs = twice(tmp_path, "run", ["refine", "--checkpoint", str(ckpts[0]), "--episodes", "2", "--save-every", "1",
                                   "--max-steps", "80", "--quiet"])
    for ep in ("ep000", "ep001", "ep002"):
        assert file_hashes(runs[0] / ep) == file_hashes(runs[1] / ep)
    logs = [[strip(r) for r in csv.DictReader(open(r / "training.csv"))] for r in runs]
    assert logs[0] == logs[1] and len(logs[0]) == 2


def test_train_bc(data, tmp_path):
    outs = twice(tmp_path, "bc", ["train-bc", "--data", str(data[0]), "--epochs", "2", "--quiet"])
    assert file_hashes(outs[0]) == file_hashes(outs[1])


def test_train_ppo(tmp_path):
    outs = twice(tmp_path, "ppo", ["train-ppo", "--timesteps", "256", "--envs", "1", "--quiet"])
    assert file_hashes(outs[0]) == file_hashes(outs[1])


def test_bench(ckpts, tmp_path):
    outs = twice(tmp_path, "bench", ["bench", "--methods", "era,vpf,era-nocws", "--checkpoint", str(ckpts[0]),
                                     "--episodes", "1", "--max-steps", "80", "--quiet"])
    rows = [strip(json.loads((o / "results.json").read_text())) for o in outs]
    assert rows[0]["rows"] == rows[1]["rows"] and rows[0]["episodes"] == rows[1]["episodes"]


def test_validate_and_explain(ckpts, tmp_path):
    for cmd, name in (("validate", "validate.json"), ("explain", "explain.json")):
        outs = twice(tmp_path, cmd, [cmd, "--checkpoint", str(ckpts[0]), "--max-steps", "80"])
        a, b = (strip(json.loads((o / name).read_text())) for o in outs)
        a.pop("meta"), b.pop("meta")  # names the output folder
        assert a == b


def test_scale_and_latency_agree_on_everything_but_time(ckpts, tmp_path):
    outs = twice(tmp_path, "scale", ["scale", "--checkpoint", str(ckpts[0]), "--sizes", "3000", "--index",
                                     "exact,hnsw", "--quiet"])
    rows = [json.loads((o / "scale.json").read_text())["rows"] for o in outs]
    keep = ("label", "bank_size", "payload_mb", "backend", "recall_at_5")
    assert [{k: r[k] for k in keep} for r in rows[0]] == [{k: r[k] for k in keep} for r in rows[1]]
    outs = twice(tmp_path, "latency", ["latency", "--checkpoint", str(ckpts[0]), "--batch", "1"])
    reps = [json.loads((o / "latency.json").read_text()) for o in outs]
    assert reps[0]["footprint"] == reps[1]["footprint"]


def test_soak(ckpts, tmp_path):
    outs = twice(tmp_path, "soak", ["soak", "--checkpoint", str(ckpts[0]), "--episodes", "2", "--max-steps", "60",
                                    "--quiet"])
    rows = [strip(json.loads((o / "soak.json").read_text())["rows"]) for o in outs]
    assert rows[0] == rows[1]


def test_demo_deploys_a_dagger_round_refines_it_and_reads_every_checkpoint_against_vpf_and_the_planner(tmp_path):
    outs = twice(tmp_path, "demo", ["demo", "--episodes", "1", "--dataset-episodes", "3", "--epochs", "1",
                                    "--max-steps", "300", "--dagger-rounds", "1", "--refine-episodes", "1", "--quiet"])
    rows = [strip(json.loads((o / "results.json").read_text())["rows"]) for o in outs]
    methods = ["ERA-0", "ERA-DAgger1", "ERA-DAgger1+1", "vpf", "planner"]
    assert rows[0] == rows[1] and [r["method"] for r in rows[0]] == methods * 2
    assert rows[0][2]["refinement_episodes"] == 1
    for part in ("era0", "dagger/round1", "refine/ep001"):
        assert file_hashes(outs[0] / part) == file_hashes(outs[1] / part)
    # the round is pretrained on the expert data and the corrections its verified ERA-0 flew, and its
    # condensed bank stands for every engaged pair of both (each entry's span of steps)
    from era.retrieval import checkpoint
    from era.train import dataset

    engaged = sum(int((dataset.load(outs[0] / p).counts > 0).sum()) for p in ("expert.npz", "dagger/corrections1.npz"))
    bank = checkpoint.load(outs[0] / "dagger" / "round1").bank
    assert int(bank.span.sum()) == engaged and len(bank) < engaged
    report = (outs[0] / "report.md").read_text()
    assert "DAgger (1 round(s)): round 1 kept" in report and "deployed checkpoint is dagger/round1/" in report
    assert "ERA-DAgger1+1 > vpf on success_rate" in report and "ERA-DAgger1 > planner on success_rate" in report
