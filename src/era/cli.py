"""The ``era`` command (DESIGN §8). Every subcommand has ``--help``; bad usage or bad input
exits non-zero with one line on stderr."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import __version__
from .config import PROFILES, BenchConfig, DatasetConfig, to_dict
from .errors import EraError, InputError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage dump
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def _list(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {v}")
    return v


def _positive_int(text: str) -> int:
    v = _non_negative_int(text)
    if v == 0:
        raise argparse.ArgumentTypeError("expected an integer > 0, got 0")
    return v


# -- commands ------------------------------------------------------------------------------


def cmd_dataset(args: argparse.Namespace) -> int:
    from . import dataset

    cfg = DatasetConfig(episodes=args.episodes, seed=args.seed, max_steps=args.max_steps)
    tic = time.perf_counter()
    ds = dataset.generate(cfg, workers=args.workers, progress=not args.quiet)
    if len(ds) == 0:
        raise InputError("no episode reached the goal: the data set would be empty, nothing written")
    dataset.save(ds, args.out)
    engaged = int((ds.counts > 0).sum())
    print(f"expert data set: {len(ds)} pairs ({engaged} with a non-empty event list) from "
          f"{int(ds.episode_kept.sum())}/{cfg.episodes} goal-reaching episodes "
          f"in {time.perf_counter() - tic:.1f} s -> {args.out}")
    return 0


def _bench_config(args: argparse.Namespace) -> BenchConfig:
    return BenchConfig(blocks=tuple(args.blocks), episodes=args.episodes, max_steps=args.max_steps,
                       seed=args.seed, workers=args.workers)


def run_bench(methods: list[str], cfg: BenchConfig, out: Path, scenario_path: str | None = None,
              quiet: bool = False) -> str:
    """Run the benchmark, write results under ``out`` and return the printed table."""
    from .bench.protocol import run_benchmark
    from .bench.report import format_table, write_results
    from .world.scenario import load_scenario

    scenario = load_scenario(scenario_path) if scenario_path else None
    tic = time.perf_counter()
    result = run_benchmark(methods, cfg, scenario=scenario, progress=not quiet)
    meta = {"era_version": __version__, "methods": methods, "config": to_dict(cfg),
            "scenario": scenario_path, "wall_s": round(time.perf_counter() - tic, 2)}
    write_results(result, out, meta)
    table = format_table(result.rows)
    if scenario is not None:
        clear = "\n".join(f"  {r['method']}: min clearance per episode "
                          + ", ".join("-" if c is None else f"{c:.3f}" for c in r["min_clearance"])
                          for r in result.rows)
        table += clear + "\n"
    return table


def cmd_bench(args: argparse.Namespace) -> int:
    if args.checkpoint or args.models:
        raise InputError("--checkpoint / --models: no method that takes them is available yet (only 'vpf')")
    table = run_bench(args.methods, _bench_config(args), Path(args.out), args.scenario, args.quiet)
    print(table)
    print(f"results -> {args.out}/results.json, results.csv, results.png")
    return 0


def cmd_bench_world(args: argparse.Namespace) -> int:
    from .bench.world_speed import measure

    print(f"world throughput, {args.intruders} active intruders, {args.steps} steps (single process):")
    for b in args.batch:
        r = measure(b, args.intruders, args.steps)
        print(f"  B={b:>5}: {r.world_steps_per_s:>12,.0f} env-steps/s (world + spawner)   "
              f"{r.with_events_steps_per_s:>12,.0f} env-steps/s (with event extraction)")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .io import write_text

    out = Path(args.out)
    cfg = BenchConfig(episodes=args.episodes, workers=args.workers)
    print(f"ERA demo: the VPF teacher on the benchmark blocks {', '.join(cfg.blocks)} "
          f"({cfg.episodes} episodes each, {cfg.max_steps}-step limit) -> {out}")
    table = run_bench(["vpf"], cfg, out, quiet=args.quiet)
    print(table)
    write_text(out / "report.md", "# ERA demo\n\nThe VPF teacher on the benchmark protocol "
               "(DESIGN §6).\n\n```\n" + table + "```\n\n![rates](results.png)\n")
    print(f"report -> {out}/report.md (with results.json, results.csv, results.png)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="era", description="ERA: Event-Retrieve-Action for interpretable UAV avoidance.")
    p.add_argument("--version", action="version", version=f"era {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    d = sub.add_parser("dataset", help="generate the expert (VPF) demonstration data set")
    d.add_argument("--episodes", type=_positive_int, default=DatasetConfig.episodes)
    d.add_argument("--seed", type=_non_negative_int, default=DatasetConfig.seed)
    d.add_argument("--max-steps", type=_positive_int, default=DatasetConfig.max_steps)
    d.add_argument("--workers", type=_non_negative_int, default=0, help="processes (0: every core)")
    d.add_argument("--out", required=True, help="output file (.npz)")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=cmd_dataset)

    b = sub.add_parser("bench", help="run the benchmark protocol and write results.json / .csv / .png")
    b.add_argument("--methods", type=_list, default=["vpf"], help="comma-separated method names")
    b.add_argument("--checkpoint", help="ERA checkpoint directory (for era methods)")
    b.add_argument("--models", help="baseline models, e.g. bc=DIR,ppo=DIR")
    b.add_argument("--blocks", type=_list, default=list(BenchConfig.blocks),
                   help=f"comma-separated blocks among {', '.join(PROFILES)}")
    b.add_argument("--episodes", type=_positive_int, default=BenchConfig.episodes)
    b.add_argument("--max-steps", type=_positive_int, default=BenchConfig.max_steps)
    b.add_argument("--seed", type=_non_negative_int, default=BenchConfig.seed)
    b.add_argument("--workers", type=_non_negative_int, default=0, help="processes (0: every core)")
    b.add_argument("--scenario", help="run a user-written encounter (JSON) instead of the blocks")
    b.add_argument("--out", required=True, help="output directory")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=cmd_bench)

    w = sub.add_parser("bench-world", help="print the simulator's throughput in env-steps/s")
    w.add_argument("--batch", type=lambda t: [_positive_int(x) for x in _list(t)], default=[1, 256],
                   help="comma-separated batch sizes")
    w.add_argument("--intruders", type=_non_negative_int, default=22)
    w.add_argument("--steps", type=_positive_int, default=400)
    w.set_defaults(func=cmd_bench_world)

    m = sub.add_parser("demo", help="the main job on embedded defaults (report under runs/demo)")
    m.add_argument("--out", default="runs/demo")
    m.add_argument("--episodes", type=_positive_int, default=BenchConfig.episodes)
    m.add_argument("--workers", type=_non_negative_int, default=0)
    m.add_argument("--quiet", action="store_true")
    m.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except EraError as exc:
        sys.stderr.write(f"era {args.command}: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("era: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
