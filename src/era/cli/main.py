"""The ``era`` command: every subcommand, in the order ``era --help`` lists them. Every
subcommand has ``--help``; bad usage or bad input exits non-zero with one line on stderr."""

from __future__ import annotations

import argparse
import sys

from era import __version__
from era.cli import bench, data, explain, perf, reproduce
from era.cli.common import HelpFormatter, Parser
from era.controllers.registry import CONTROLLERS
from era.errors import ConfigError, EraError


def build_parser() -> argparse.ArgumentParser:
    methods = ", ".join(CONTROLLERS)
    p = Parser(prog="era", description="ERA: Event-Retrieve-Action for interpretable UAV avoidance.",
               formatter_class=HelpFormatter)
    p.add_argument("--version", action="version", version=f"era {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser, metavar="COMMAND")
    data.add_dataset(sub)
    bench.add_bench(sub, methods)
    data.add_pretrain(sub)
    explain.add_explain(sub)
    explain.add_replay(sub, methods)
    data.add_train_bc(sub)
    data.add_train_ppo(sub)
    data.add_refine(sub)
    bench.add_ablate(sub)
    explain.add_validate(sub)
    explain.add_fidelity(sub)
    perf.add_latency(sub)
    perf.add_scale(sub)
    bench.add_bench_world(sub)
    bench.add_robustness(sub)
    reproduce.add_demo(sub)
    reproduce.add_reproduce(sub)
    perf.add_soak(sub)
    return p


def _flag_names(parser: argparse.ArgumentParser, command: str) -> dict[str, str]:
    """Config field / destination name -> the flag a user typed, for the chosen subcommand."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:
            options = [a for a in action.choices[command]._actions if a.option_strings]
            return {**{getattr(a, "config_field", a.dest): a.option_strings[-1] for a in options},
                    **{a.dest: a.option_strings[-1] for a in options}}
    return {}


def _user_message(exc: EraError, flags: dict[str, str]) -> str:
    """Errors name the flag a user typed (``--save-every``), not the config field behind it."""
    if isinstance(exc, ConfigError):
        name = str(exc.field).rsplit(".", 1)[-1]
        if name in flags:
            return f"{flags[name]} {exc.value!r}: expected {exc.expected}"
    text = str(exc)
    head, sep, rest = text.partition(":")
    if sep and head in flags:
        return f"{flags[head]}:{rest}"
    return text


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except EraError as exc:
        sys.stderr.write(f"era {args.command}: error: {_user_message(exc, _flag_names(parser, args.command))}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("era: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
