"""``era ablate``: every row built, refined, benchmarked and compared; re-running resumes."""

import json
import subprocess
import sys

import pytest

from era.errors import ConfigError, InputError
from era.eval.ablation import ablate
from era.eval.ablation_variants import VARIANTS, era0_label, variant_label
from era.eval.config import ABLATION_ROWS, AblationConfig, BenchConfig
from era.train.config import DatasetConfig
from era.train.refine_config import RefineConfig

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
    for row in ABLATION_ROWS:
        assert variant_label(row, TINY) in labels and era0_label(VARIANTS[row], TINY) in labels
    assert {"vpf", "oracle"} <= labels
    assert len(result.rows) == len(labels) * len(TINY.bench.blocks)
    assert all("success_rate_ci95" in r and "deadlock_rate" in r for r in result.rows)
    assert len(result.comparisons) == len(ABLATION_ROWS) * len(TINY.bench.blocks)
    text = (out / "ablation.md").read_text()
    assert "improved@ep1" in text and "vs its ERA-0" in text and "collision steps / flight vs VPF" in text
    assert json.loads((out / "comparisons.json").read_text())["comparisons"][0]["vs_vpf"]["other"] == "vpf"
    # the "all" source is pretrained on the oracle's covering data, with the fallback on; the levers' is the given
    # one, the paper row's is pretrained on the paper's gentle set
    from era.artifacts import checkpoint

    allsrc = checkpoint.load(out / "models" / "oracle+fallback")
    assert allsrc.era.confidence_fallback and allsrc.era.reliability_floor == 0.0
    assert checkpoint.load(out / "runs" / "improved" / "ep001").era.reliability_floor == 0.05
    assert (out / "models" / "given").is_dir() and (out / "data" / "paper.npz").is_file()
    assert not (out / "data" / "vpf.npz").exists()  # the given checkpoint is the covering VPF data's ERA-0
    # a second run finds every step done: nothing is generated, pretrained, refined or benchmarked
    import era.eval.ablation as ab
    import era.eval.protocol as protocol

    def boom(*a, **k):
        raise AssertionError("a finished step ran again")

    monkeypatch.setattr(protocol, "run_methods", boom)
    monkeypatch.setattr("era.train.refine.refine", boom)
    monkeypatch.setattr("era.train.pretrain.build_checkpoint", boom)
    again = ab.ablate(tiny_checkpoint[0], TINY, out, progress=False)
    assert again.rows == result.rows
    # fewer rows of the same ablation: read from what is there, nothing runs
    one = ab.ablate(tiny_checkpoint[0], AblationConfig(**{**TINY.__dict__, "rows": ("teacher",)}), out, progress=False)
    assert {r["method"] for r in one.rows} == {"vpf", "oracle", "era-0[given]", "teacher@ep1"}
    with pytest.raises(InputError, match="another configuration"):
        ab.ablate(tiny_checkpoint[0], AblationConfig(**{**TINY.__dict__, "references": ("vpf",)}), out,
                  progress=False)


def test_cli_ablate_help_and_bad_rows(tmp_path):
    r = subprocess.run([sys.executable, "-m", "era.cli", "ablate", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "--bench-episodes" in r.stdout
    r = subprocess.run([sys.executable, "-m", "era.cli", "ablate", "--checkpoint", str(tmp_path), "--rows", "nope",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode != 0 and "rows" in r.stderr and "Traceback" not in r.stderr
