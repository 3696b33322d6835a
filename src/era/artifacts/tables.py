"""Text tables: the fixed-width tables the commands print and the markdown tables of their reports.

Cells arrive as strings (each caller formats its own numbers); these functions only lay them out,
so every table of the project aligns and rules its columns the same way.
"""

from __future__ import annotations

from typing import Sequence


def text_table(head: Sequence[str], body: Sequence[Sequence[str]], widths: Sequence[int] | None = None,
               sep: str = "  ", rule: bool = False, indent: str = "") -> list[str]:
    """Lines of a fixed-width table: the first column left-aligned, the others right-aligned.

    Args:
        head: the header cells.
        body: the rows' cells.
        widths: each column's width (a longer cell widens its own line only); default: the widest
            cell of the column.
        sep: text between columns.
        rule: a dashed line (as wide as each column) under the header.
        indent: text before every line.
    """
    rows = [list(head), *(list(r) for r in body)]
    widths = list(widths) if widths is not None else [max(len(r[i]) for r in rows) for i in range(len(head))]

    def line(cells: list[str]) -> str:
        return indent + sep.join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    return [line(rows[0]), *([indent + sep.join("-" * w for w in widths)] if rule else []), *map(line, rows[1:])]


def markdown_table(head: Sequence[str], body: Sequence[Sequence[str]], compact_rule: bool = False) -> list[str]:
    """Lines of a markdown table (``| a | b |``); the rule under the header is ``| --- | --- |``, or
    ``|---|---|`` with ``compact_rule``."""
    rule = "|" + "---|" * len(head) if compact_rule else "| " + " | ".join("---" for _ in head) + " |"
    return ["| " + " | ".join(head) + " |", rule, *("| " + " | ".join(map(str, row)) + " |" for row in body)]
