from era.reproduce.report import elapsed_s, report_images, to_html, to_markdown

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
