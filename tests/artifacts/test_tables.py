"""The one table layout every printed table and markdown report uses."""

from era.artifacts.tables import markdown_table, text_table


def test_text_table_aligns_the_first_column_left_and_the_rest_right():
    lines = text_table(["name", "n"], [["a", "10"], ["long name", "2"]], rule=True)
    assert lines == ["name        n", "---------  --", "a          10", "long name   2"]


def test_text_table_with_fixed_widths_lets_a_long_cell_widen_its_own_line():
    lines = text_table(["k", "v"], [["abcdef", "1"]], widths=(4, 3), sep="", indent="  ")
    assert lines == ["  k     v", "  abcdef  1"]


def test_markdown_table_rules():
    assert markdown_table(["a", "b"], [["1", 2]]) == ["| a | b |", "| --- | --- |", "| 1 | 2 |"]
    assert markdown_table(["a", "b"], [], compact_rule=True) == ["| a | b |", "|---|---|"]
