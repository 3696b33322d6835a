from dataclasses import replace

from era.reproduce.config import reproduce_profile
from era.reproduce.report import elapsed_s, era_settings_block, report_images, to_html, to_markdown

BLOCKS = [("h1", "Title"), ("p", "**bold** and `code` & <escaped>"), ("ul", ["one", "two"]),
          ("table", ["a", "b"], [[1, "x"], [2, "y"]]), ("img", "fig.png", "a figure"), ("pre", "raw\n")]


def test_markdown_and_html_say_the_same():
    md = to_markdown(BLOCKS)
    assert md.startswith("# Title") and "| a | b |" in md and "![a figure](fig.png)" in md and "- two" in md
    html = to_html(BLOCKS, "t")
    assert "<b>bold</b>" in html and "<code>code</code>" in html and "&lt;escaped&gt;" in html
    assert "<td>2</td>" in html and "src='fig.png'" in html
    assert report_images(BLOCKS) == ["fig.png"]


def test_wall_time_counts_parallel_runs_once_and_not_the_pause_before_a_resumption():
    spans = {"data": (0.0, 10.0), "refine": (10.0, 100.0), "ppo": (10.0, 160.0), "bc": (100.0, 120.0),
             "table2": (1000.0, 1030.0)}  # resumed after a pause of 840 s
    assert elapsed_s(spans) == 10.0 + 150.0 + 30.0
    assert elapsed_s({}) == 0.0


def test_the_report_says_which_era_flew_and_how_often_the_fallback_did():
    cfg = reproduce_profile("tiny")
    rows = [{"method": "era@ep0", "coverage_fallback_rate": 0.0}, {"method": "vpf", "coverage_fallback_rate": None}]
    assert "the paper's ERA" in era_settings_block(rows, cfg)[1]
    assert "ERA+" not in era_settings_block(rows, cfg)[1]
    gated = rows + [{"method": "era+@ep100", "coverage_fallback_rate": 0.002},
                    {"method": "era+@ep100", "coverage_fallback_rate": 0.009}]
    text = era_settings_block(gated, cfg)[1]
    assert "the paper's ERA" in text and "except the ERA+ rows" in text and "0.2–0.9 %" in text
    ours = replace(cfg, pretrain=replace(cfg.pretrain, era=replace(cfg.pretrain.era, confidence_fallback=True)))
    rows = [{"method": "era@ep0", "coverage_fallback_rate": 0.881}, {"method": "era@ep100", "coverage_fallback_rate": 1.0},
            {"method": "vpf", "coverage_fallback_rate": None}]
    text = era_settings_block(rows, ours)[1]
    assert "not the paper's ERA" in text and "coverage fallback on" in text and "88.1–100.0 %" in text


def test_the_findings_count_reads_as_a_sentence():
    from era.eval.stats import DOES_NOT_HOLD, HOLDS, INCONCLUSIVE
    from era.reproduce.findings import Finding
    from era.reproduce.report import findings_blocks

    verdicts = [HOLDS, HOLDS, DOES_NOT_HOLD, INCONCLUSIVE]
    text = findings_blocks([Finding(f"claim {i}", HOLDS, v, "", "") for i, v in enumerate(verdicts)], "")[0][1]
    assert text.startswith("Of the paper's 4 checked findings, 2 hold on our simulator, 1 does not, 1 is inconclusive")
