from era.reproduce.report import report_images, to_html, to_markdown

BLOCKS = [("h1", "Title"), ("p", "**bold** and `code` & <escaped>"), ("ul", ["one", "two"]),
          ("table", ["a", "b"], [[1, "x"], [2, "y"]]), ("img", "fig.png", "a figure"), ("pre", "raw\n")]


def test_markdown_and_html_say_the_same():
    md = to_markdown(BLOCKS)
    assert md.startswith("# Title") and "| a | b |" in md and "![a figure](fig.png)" in md and "- two" in md
    html = to_html(BLOCKS, "t")
    assert "<b>bold</b>" in html and "<code>code</code>" in html and "&lt;escaped&gt;" in html
    assert "<td>2</td>" in html and "src='fig.png'" in html
    assert report_images(BLOCKS) == ["fig.png"]
