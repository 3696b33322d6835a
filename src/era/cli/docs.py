"""``docs/commands.md``, generated from the ``era`` command's own help (``python -m era.cli.docs``
rewrites it; a test keeps the committed page equal to what the CLI says)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from era.artifacts.io import write_text
from era.cli.main import build_parser

#: The help is wrapped at this width whatever the terminal, so the page does not depend on it.
WIDTH = 100
HEADER = ("# Commands\n\nEvery `era` command and every flag, as `era COMMAND --help` prints it (this page is "
          "generated from\nthe command's own help by `python -m era.cli.docs`, and a test keeps it current).\n")


def commands_markdown() -> str:
    """The page: ``era --help``, then one section per subcommand in the order ``era --help`` lists them."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(WIDTH)
    try:
        parser = build_parser()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parts = [HEADER, "```text\n" + parser.format_help().rstrip() + "\n```\n"]
        for name, command in sub.choices.items():
            parts.append(f"## `era {name}`\n\n```text\n{command.format_help().rstrip()}\n```\n")
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    out = Path(argv[0] if argv else Path(__file__).resolve().parents[3] / "docs" / "commands.md")
    write_text(out, commands_markdown())
    print(f"commands -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
