"""`era reproduce` end to end on the tiny profile: every stage, every file the report names,
resumption without repeating a stage, refusal to mix runs, and a failing stage named."""

import json

import pytest

from era.errors import InputError
from era.reproduce import experiments
from era.reproduce.config import reproduce_profile
from era.reproduce.layout import Layout
from era.reproduce.pipeline import EXPERIMENTS, reproduce
from era.reproduce.report import build_report, report_images
from era.reproduce.stages import StageError, StageStore

TRAINING = ["data", "pretrain", "refine", "refine-improved", "refine-norphys", "pretrain-25pct", "pretrain-50pct", "bc",
            "bc-25pct", "bc-50pct", "ppo", "refine-25pct", "refine-50pct", "mpc-solver"]


@pytest.mark.xdist_group("ray-and-reproduction")
def test_tiny_profile_runs_every_stage_once_and_writes_the_whole_report(tiny_reproduction, tmp_path, monkeypatch):
    cfg = reproduce_profile("tiny")
    out = tmp_path / "run"

    # a stage that fails stops the run with its name and keeps what finished before it
    def broken(lay, cfg, progress):
        raise RuntimeError("disk on fire")

    monkeypatch.setitem(experiments.EXPERIMENT_FUNCS, "table4", broken)
    with pytest.raises(StageError, match="table4.*disk on fire"):
        reproduce(cfg, out, progress=False)
    done = {p.stem for p in (out / "stages").glob("*.json")}
    assert done == set(TRAINING) | {"table2", "powered", "fig3", "fig4", "figures"}
    assert not (out / "report.md").exists()

    # while it is unfinished, --report-only writes what is there and says what is still to come
    partial = reproduce(cfg, out, report_only=True)
    text = partial.report.read_text()
    assert partial.ran == [] and "A partial report" in text and "table4, table5, robustness, ablation are still" in text
    assert "judged on the powered table" in text and text.count("Not finished yet in this run") == 4

    # the re-run performs only what is left
    monkeypatch.undo()
    result = reproduce(cfg, out, progress=False)
    assert result.ran == ["table4", "table5", "robustness", "ablation"]
    assert set(result.skipped) >= set(TRAINING) | {"table2", "powered", "fig3", "fig4", "figures"}

    # every table and figure the report names exists, in both renderings
    md, html = (out / "report.md").read_text(), (out / "report.html").read_text()
    assert "partial report" not in md and "Not finished yet" not in md
    for heading in ("Table II", "Table III", "Fig. 3", "Fig. 4", "Fig. 5", "Fig. 6", "Fig. 7", "Fig. 8", "Table IV",
                    "Table V", "Findings", "Wall time", "powered", "ablation of the refinement",
                    "collision steps / flight vs VPF"):
        assert heading in md and heading in html
    spans = StageStore.open(out, cfg).timings()
    assert set(spans) == set(TRAINING) | set(EXPERIMENTS) and all(end >= start for start, end in spans.values())
    assert "wall time of the run" in md
    images = report_images(build_report(Layout(out), cfg, spans))
    assert len(images) >= 10 and all((out / p).is_file() and (out / p).stat().st_size > 1000 for p in images)
    assert all(p in md and p in html for p in images)
    rows = json.loads((out / "experiments" / "table2" / "results.json").read_text())["rows"]
    labels = {r["method"] for r in rows}
    assert labels == {"era@ep0", "era@ep1", "era@ep2", "era+@ep1", "era-norphys", "era-nocws", "era-verified@ep1", "vpf",
                      "bc", "ppo", "mpc", "planner", "oracle", "era-25pct", "bc-25pct", "era-50pct", "bc-50pct"}
    powered = json.loads((out / "experiments" / "powered" / "results.json").read_text())["rows"]
    assert {r["method"] for r in powered} == labels and all(r["n_episodes"] == cfg.powered.episodes for r in powered)
    assert "judged on the powered table" in md and "success_rate_ci95" in powered[0]
    assert {r["block"] for r in rows} == {"medium", "extreme"}
    assert "0.5323" in md  # the paper's ERA-100 medium success stands beside ours
    ablation = json.loads((out / "experiments" / "ablation" / "results.json").read_text())["rows"]
    assert {r["method"] for r in ablation} == {"vpf", "planner", "oracle", "era-0[given]", "era-0[oracle]", "paper@ep1",
                                               "data-oracle@ep1", "era-0[given+fallback+gate]",
                                               "era-0[given+fallback+gate+verify+search]"}
    # the paper's ERA and the verified one side by side, in Table II and in the ablation
    assert "era-verified@ep1" in md and "era-0[given+fallback+gate+verify+search]" in md
    assert "data-oracle@ep1" in md and "data-oracle@ep1" in html

    # a third run has nothing to do
    again = reproduce(cfg, out, progress=False)
    assert again.ran == []

    # failing, reporting and resuming left the rows and the checkpoints of an uninterrupted run
    assert drop(rows) == drop(table2_rows(tiny_reproduction))
    for ckpt in CHECKPOINTS:
        assert manifest(out / ckpt) == manifest(tiny_reproduction / ckpt), ckpt


CHECKPOINTS = ("models/era0", "runs/main/ep002", "runs/norphys/ep001", "runs/25pct/ep001", "models/bc", "models/ppo")


def table2_rows(root):
    return json.loads((root / "experiments" / "table2" / "results.json").read_text())["rows"]


def drop(rows):
    """Rows without their wall-clock measurement."""
    return [{k: v for k, v in r.items() if k != "reaction_time_ms"} for r in rows]


def manifest(ckpt):
    return json.loads((ckpt / "manifest.json").read_text())["files"]


@pytest.mark.xdist_group("ray-and-reproduction")
def test_the_tiny_profile_on_ray_gives_the_checkpoints_and_rows_of_the_local_run(tiny_reproduction, tmp_path):
    # started locally, training runs and episodes as Ray tasks (every training stage and Table II)
    pytest.importorskip("ray")
    on_ray = tmp_path / "ray"
    reproduce(reproduce_profile("tiny"), on_ray, backend="ray", only=("table2",), progress=False)
    import ray

    assert not ray.is_initialized()
    assert drop(table2_rows(on_ray)) == drop(table2_rows(tiny_reproduction))
    for ckpt in CHECKPOINTS:
        assert manifest(on_ray / ckpt) == manifest(tiny_reproduction / ckpt), ckpt


def test_a_folder_of_another_run_or_of_anything_else_is_refused(tmp_path):
    tiny = reproduce_profile("tiny")
    StageStore.open(tmp_path / "a", tiny)
    other = reproduce_profile("quick")
    with pytest.raises(InputError, match="another config"):
        StageStore.open(tmp_path / "a", other)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "precious.txt").write_text("not ours")
    with pytest.raises(InputError, match="not empty"):
        StageStore.open(tmp_path / "b", tiny)


def test_a_partial_report_needs_a_run_with_its_table_ii(tmp_path):
    cfg = reproduce_profile("tiny")
    with pytest.raises(InputError, match="holds no era reproduce run"):
        reproduce(cfg, tmp_path / "none", report_only=True)
    with pytest.raises(InputError, match="--only has nothing to select"):
        reproduce(cfg, tmp_path / "none", only=("table2",), report_only=True)


def test_unknown_experiments_are_refused_before_anything_runs(tmp_path):
    with pytest.raises(InputError, match="bogus"):
        reproduce(reproduce_profile("tiny"), tmp_path / "x", only=("bogus",), progress=False)
    assert not (tmp_path / "x").exists()
    assert set(EXPERIMENTS) == set(experiments.EXPERIMENT_FUNCS)


def test_every_profile_round_trips_and_its_ablation_starts_from_its_own_data():
    from dataclasses import replace

    from era.config import from_dict, to_dict
    from era.errors import ConfigError
    from era.reproduce.config import REPRODUCE_PROFILES, ReproduceConfig
    from era.train.config import DatasetConfig

    for name in REPRODUCE_PROFILES:
        cfg = reproduce_profile(name)
        assert from_dict(ReproduceConfig, to_dict(cfg)) == cfg  # optional nested configs (powered, ablation) too
    full = reproduce_profile("full")
    assert full.ablation.given_data == "paper" and full.ablation.bench == full.powered
    with pytest.raises(ConfigError, match="ablation"):
        replace(full, ablation=replace(full.ablation, paper_dataset=DatasetConfig.paper(episodes=7)))
