"""``era ablate``: every row built, refined, benchmarked and compared; re-running resumes."""

import json
import subprocess
import sys

import pytest

from era.errors import ConfigError, InputError
from era.eval.config import BenchConfig
from era.reproduce.ablation import VARIANTS, ablate, era0_label, row_label, variant_label
from era.reproduce.config import ABLATION_ROWS, ABLATION_STUDIES, AblationConfig
from era.train.config import DatasetConfig
from era.train.refine.config import RefineConfig

TINY = AblationConfig(
    refine=RefineConfig(episodes=1, save_every=1, max_steps=40),
    dataset=DatasetConfig(episodes=2, max_steps=40, mix_expert_share=0.5),
    paper_dataset=DatasetConfig.paper(episodes=2, max_steps=40, episode_rule="all"),  # 40 steps reach no goal
    bench=BenchConfig(episodes=2, max_steps=40, seed=777, workers=1, bootstrap_resamples=200))


def test_every_row_has_a_variant_and_bad_configs_are_refused():
    assert set(VARIANTS) == set(ABLATION_ROWS)
    with pytest.raises(ConfigError, match="rows"):
        AblationConfig(rows=("paper", "magic"))
    with pytest.raises(ConfigError, match="bench.seed"):
        AblationConfig(bench=BenchConfig(seed=0))
    with pytest.raises(ConfigError, match="references"):
        AblationConfig(references=("oracle",))
    with pytest.raises(ConfigError, match="given_data"):
        AblationConfig(given_data="gentle")


def test_tiny_ablation_builds_every_row_and_resumes(tiny_checkpoint, tmp_path, monkeypatch):
    out = tmp_path / "ab"
    result = ablate(tiny_checkpoint[0], TINY, out, progress=False)
    labels = {r["method"] for r in result.rows}
    for row in TINY.rows:
        assert variant_label(row, TINY) in labels and era0_label(VARIANTS[row], TINY) in labels
    assert {"vpf", "planner", "oracle"} <= labels
    assert len(result.rows) == len(labels) * len(TINY.bench.blocks)
    assert all("success_rate_ci95" in r and "deadlock_rate" in r for r in result.rows)
    assert len(result.comparisons) == len(TINY.rows) * len(TINY.bench.blocks)
    text = (out / "ablation.md").read_text()
    assert "improved@ep1" in text and "vs its ERA-0" in text and "collision steps / flight vs VPF" in text
    assert json.loads((out / "comparisons.json").read_text())["comparisons"][0]["vs_vpf"]["other"] == "vpf"
    # the "all" source is pretrained on the oracle's covering data, with the fallback on; the levers' is the given
    # one, the paper row's is pretrained on the paper's gentle set
    from era.retrieval import checkpoint

    allsrc = checkpoint.load(out / "models" / "oracle+fallback")
    assert allsrc.era.confidence_fallback and allsrc.era.reliability_floor == 0.0
    assert checkpoint.load(out / "runs" / "improved" / "ep001").era.reliability_floor == 0.05
    assert (out / "models" / "given").is_dir() and (out / "data" / "paper.npz").is_file()
    assert not (out / "data" / "vpf.npz").exists()  # the given checkpoint is the covering VPF data's ERA-0
    # a second run finds every step done: nothing is generated, pretrained, refined or benchmarked
    import era.eval.protocol as protocol
    import era.reproduce.ablation as ab

    def boom(*a, **k):
        raise AssertionError("a finished step ran again")

    monkeypatch.setattr(protocol, "run_methods", boom)
    monkeypatch.setattr("era.train.refine.run.refine", boom)
    monkeypatch.setattr("era.train.pretrain.build_checkpoint", boom)
    again = ab.ablate(tiny_checkpoint[0], TINY, out, progress=False)
    assert again.rows == result.rows
    # fewer rows of the same ablation: read from what is there, nothing runs
    one = ab.ablate(tiny_checkpoint[0], AblationConfig(**{**TINY.__dict__, "rows": ("teacher",)}), out, progress=False)
    assert {r["method"] for r in one.rows} == {"vpf", "planner", "oracle", "era-0[given]", "teacher@ep1"}
    with pytest.raises(InputError, match="another configuration"):
        ab.ablate(tiny_checkpoint[0], AblationConfig(**{**TINY.__dict__, "references": ("vpf",)}), out,
                  progress=False)


def test_verification_study_reads_each_row_against_the_unverified_era0_the_paper_and_the_planner(tiny_checkpoint,
                                                                                                  tmp_path):
    from era.retrieval import checkpoint

    cfg = AblationConfig(**{**TINY.__dict__, "rows": ABLATION_STUDIES["verification"]})
    result = ablate(tiny_checkpoint[0], cfg, tmp_path / "ab", progress=False)
    labels = {r["method"] for r in result.rows}
    assert {"era-0[given]", "era-0[given+fallback+gate]", "era-0[given+fallback+gate+verify]",
            "era-0[given+fallback+gate+verify+search]", "era-0[planner+fallback+gate+verify+search]",
            "era-0[given+fallback+gate+verify+search+retrain2]", "verify+corrections@ep1", "verify+all@ep1", "vpf",
            "planner", "oracle"} == labels
    # a decision-time row is its ERA-0, read against the unverified one; a refined row against its own ERA-0
    by_row = {c["row"]: c for c in result.comparisons if c["block"] == TINY.bench.blocks[0]}
    assert by_row["verify"]["method"] == row_label("verify", cfg) == "era-0[given+fallback+gate+verify]"
    assert by_row["verify"]["vs_era0"]["other"] == "era-0[given+fallback+gate]"
    assert by_row["verify+all"]["vs_era0"]["other"] == "era-0[planner+fallback+gate+verify+search]"
    assert by_row["verify+search"]["vs_planner"]["other"] == "planner"
    assert by_row["verify+search"]["collision_steps_vs_planner"]["verdict"] in ("holds", "does not hold", "inconclusive")
    verified = [r for r in result.rows if r["method"] == "era-0[given+fallback+gate+verify+search]"]
    assert all(r["unsafe_proposal_rate"] is not None for r in verified)
    assert all(r.get("unsafe_proposal_rate") is None for r in result.rows if r["method"] == "era-0[given]")
    assert (tmp_path / "ab" / "data" / "planner.npz").is_file()
    # each DAgger round's corrections are a data set, and its ERA-0 is pretrained on them and the given data
    for r in (1, 2):
        assert (tmp_path / "ab" / "data" / f"given+fallback+gate+verify+search+retrain{r}.npz").is_file()
    from era.train import dataset

    retrained = checkpoint.load(tmp_path / "ab" / "models" / "given+fallback+gate+verify+search+retrain2")
    parts = ["vpf", "given+fallback+gate+verify+search+retrain1", "given+fallback+gate+verify+search+retrain2"]
    engaged = sum(int((dataset.load(tmp_path / "ab" / "data" / f"{p}.npz").counts > 0).sum()) for p in parts)
    assert retrained.era.verify and len(retrained.bank) == engaged
    nosearch = checkpoint.load(tmp_path / "ab" / "models" / "given+fallback+gate+verify")
    assert nosearch.era.verify and not nosearch.era.verification.search and nosearch.era.confidence_fallback
    assert not checkpoint.load(tmp_path / "ab" / "models" / "given").era.verify  # the paper's ERA
    text = (tmp_path / "ab" / "ablation.md").read_text()
    assert "unsafe proposals" in text and "success vs planner" in text


def test_a_folder_made_before_a_config_field_existed_resumes_while_that_field_is_at_its_default(tiny_checkpoint,
                                                                                                  tmp_path):
    from era.reproduce.ablation import _open

    _open(tmp_path, tiny_checkpoint[0], TINY)
    path = tmp_path / "ablation.json"
    identity = json.loads(path.read_text())
    del identity["config"]["dataset"]["teacher_checkpoint"]  # as written before the field was added
    identity.pop("sha256", None)
    from era.artifacts.io import write_json

    write_json(path, identity)
    _open(tmp_path, tiny_checkpoint[0], TINY)  # the field at its default: the same ablation
    with pytest.raises(InputError, match="another configuration"):
        _open(tmp_path, tiny_checkpoint[0], AblationConfig(**{**TINY.__dict__, "dataset": DatasetConfig(episodes=3)}))


def test_cli_ablate_help_and_bad_rows(tmp_path):
    r = subprocess.run([sys.executable, "-m", "era.cli", "ablate", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "--bench-episodes" in r.stdout
    r = subprocess.run([sys.executable, "-m", "era.cli", "ablate", "--checkpoint", str(tmp_path), "--rows", "nope",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode != 0 and "rows" in r.stderr and "Traceback" not in r.stderr
