"""What every command group shares: the one-line-error parser, the help formatter that shows
defaults, and the options many commands take (``--out``, ``--quiet``, ``--workers``, ...)."""

from __future__ import annotations

import argparse
import sys

from era.cli.flags import Flag, add_flags, comma_list, non_negative_float
from era.errors import InputError
from era.eval.config import BenchConfig
from era.retrieval.config import INDEX_KINDS
from era.world.spawners.config import PROFILES
from era.world.spawners.registry import BLOCKS


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage dump
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


class HelpFormatter(argparse.HelpFormatter):
    """Every flag's help line ends with its default (when it has one worth saying)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if "%(default)" in text or not action.option_strings or d is None or d is False or d is argparse.SUPPRESS:
            return text
        shown = ",".join(map(str, d)) if isinstance(d, (list, tuple)) else d
        return f"{text} (default: {str(shown).replace('%', '%%')})"


def command(sub, name: str, help: str, func) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help, description=help, formatter_class=HelpFormatter)
    p.set_defaults(func=func)
    return p


def out(p: argparse.ArgumentParser, what: str, required: bool = True, default: str | None = None,
        force: bool = True) -> None:
    p.add_argument("--out", required=required, default=default, help=what)
    if force:
        p.add_argument("--force", action="store_true",
                       help="replace this command's own earlier output at --out (never anything else)")


def quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def workers(p: argparse.ArgumentParser, source: object = BenchConfig) -> None:
    add_flags(p, source, WORKERS_FLAG)


def executor(p: argparse.ArgumentParser) -> None:
    p.add_argument("--executor", default="local", choices=["local", "ray"],
                   help="where episodes and training runs execute: local processes or Ray tasks")
    p.add_argument("--address", help="Ray cluster address for --executor ray (default: start Ray on this machine)")


def index(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--index", default=None, choices=list(INDEX_KINDS), help=what)


def blocks_help(single: bool) -> str:
    return (("one block" if single else "comma-separated blocks")
            + f" among {', '.join(PROFILES if single else BLOCKS)}")


def blocks(p: argparse.ArgumentParser, single: bool, default: list[str]) -> None:
    p.add_argument("--blocks", type=comma_list, default=default, help=blocks_help(single))


#: ``--blocks`` of the commands that fly the benchmark's blocks (its default from the config).
BLOCKS_FLAG = {"blocks": Flag(blocks_help(False))}

#: ``--workers`` (its default from the config).
WORKERS_FLAG = {"workers": Flag()}

#: The condensed bank's two settings (``PretrainConfig.bank_every`` / ``bank_merge_latent``).
BANK_FLAGS = {"bank_every": Flag(positive=True), "bank_merge_latent": Flag(type=non_negative_float)}


def one_block(names: list[str]) -> str:
    if len(names) != 1 or names[0] not in PROFILES:
        raise InputError(f"--blocks: this command takes one block among {', '.join(PROFILES)}, got {','.join(names)!r}")
    return names[0]
