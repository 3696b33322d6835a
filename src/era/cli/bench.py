"""``era bench``, ``bench-world``, ``robustness`` and ``ablate``: flying methods on the benchmark's blocks."""

from __future__ import annotations

import argparse
import time

from era.artifacts.outputs import check_output
from era.cli import common
from era.cli.common import BLOCKS_FLAG, WORKERS_FLAG
from era.cli.flags import (
    Flag,
    add_flags,
    comma_list,
    config_from_args,
    non_negative_float,
    non_negative_int,
    param_default,
    positive_floats,
    positive_int,
    positive_ints,
)
from era.cli.methods import parse_models, run_bench
from era.errors import InputError
from era.eval.config import BenchConfig, RobustnessConfig
from era.eval.perf.world_speed import measure
from era.forecast.config import FORECASTS
from era.reproduce.config import ABLATION_ROWS, ABLATION_STUDIES, AblationConfig
from era.world.config import DYNAMICS, PERCEPTION_PRESETS, WorldConfig

_PROTOCOL = {"episodes": Flag(positive=True), "max_steps": Flag(positive=True), "seed": Flag(), "failsafe": Flag()}
_PERCEPTION = {"perception": Flag(choices=tuple(PERCEPTION_PRESETS))}
_DYNAMICS = {"dynamics": Flag(choices=tuple(DYNAMICS))}
_JITTER = {"scenario_jitter": Flag(name="--jitter", type=non_negative_float)}


def cmd_bench(args: argparse.Namespace) -> int:
    from era.parallel import use_backend

    out = check_output(args.out, "bench", args.force)
    cfg = config_from_args(BenchConfig, args, {**BLOCKS_FLAG, **_PROTOCOL, **WORKERS_FLAG, **_PERCEPTION},
                        world=config_from_args(WorldConfig, args, _DYNAMICS))
    with use_backend(args.executor, args.address):
        table = run_bench(args.methods, cfg, out, args.scenario, args.quiet, args.checkpoint,
                          parse_models(args.models), args.index, jitter=args.jitter, record=args.record,
                          paired=args.paired, forecast=args.forecast,
                          warning_weights=args.warning_weights, search_triggers=args.search_trigger,
                          sensing_radii=args.sensing_radius)
    print(table)
    print(f"results -> {args.out}/results.json, results.csv, results.png")
    return 0


def cmd_bench_world(args: argparse.Namespace) -> int:

    print(f"world throughput, {args.intruders} active intruders, {args.steps} steps (single process), "
          f"{args.dynamics} dynamics, {args.perception} perception:")
    for b in args.batch:
        r = measure(b, args.intruders, args.steps, dynamics=args.dynamics, perception=args.perception)
        print(f"  B={b:>5}: {r.world_steps_per_s:>12,.0f} env-steps/s (world + spawner)   "
              f"{r.with_events_steps_per_s:>12,.0f} env-steps/s (with event extraction)")
    return 0


_ROBUSTNESS = {
    "blocks": Flag(common.blocks_help(False)),
    "conditions": Flag(),
    "episodes": Flag(positive=True),
    "max_steps": Flag(positive=True),
    "seed": Flag(),
}


def cmd_robustness(args: argparse.Namespace) -> int:
    from era.eval.robustness import default_methods, format_markdown, run_robustness, write_robustness

    out = check_output(args.out, "robustness", args.force)
    cfg = config_from_args(RobustnessConfig, args, {**_ROBUSTNESS, **WORKERS_FLAG})
    specs = default_methods(args.checkpoint, parse_models(args.models))
    if args.methods:
        specs = [s for s in specs if s.label in args.methods]
        missing = sorted(set(args.methods) - {s.label for s in specs})
        if missing:
            raise InputError(f"--methods: {', '.join(missing)} not available (ERA methods need --checkpoint, "
                             "BC / PPO their --models)")
    data = run_robustness(specs, cfg, progress=not args.quiet, checkpoint=args.checkpoint)
    write_robustness(data, out)
    print(format_markdown(data))
    print(f"-> {args.out}/robustness.json, robustness.csv, robustness.md, robustness.png")
    return 0


_ABLATE_REFINE = {
    "episodes": Flag(positive=True, note="per row"),
    "seed": Flag(name="--refine-seed"),
    "max_steps": Flag(positive=True),
}
_ABLATE_BENCH = {"episodes": Flag(name="--bench-episodes", positive=True), "seed": Flag()}
_ABLATE_DATA = {"episodes": Flag(name="--data-episodes", positive=True, note="of each covering data set")}
_ABLATE = {
    "given_data": Flag(choices=("vpf", "paper", "oracle", "planner", "none")),
    "rows": Flag(note=f"comma-separated: {', '.join(ABLATION_ROWS)}; default: every row of --study", unset=True),
}


def cmd_ablate(args: argparse.Namespace) -> int:
    from era.reproduce.ablation import ablate

    check_output(args.out, "ablate")
    base = AblationConfig()
    cfg = AblationConfig(
        rows=tuple(args.rows) if args.rows else ABLATION_STUDIES[args.study],
        refine=config_from_args(base.refine, args, _ABLATE_REFINE, save_every=args.episodes or 1),
        dataset=config_from_args(base.dataset, args, _ABLATE_DATA),
        given_data=None if args.given_data == "none" else args.given_data,
        bench=config_from_args(base.bench, args, {**_ABLATE_BENCH, **WORKERS_FLAG, **BLOCKS_FLAG}))
    tic = time.perf_counter()
    result = ablate(args.checkpoint, cfg, args.out, progress=not args.quiet)
    print((result.out / "ablation.md").read_text())
    print(f"ablation of {len(cfg.rows)} rows in {time.perf_counter() - tic:.0f} s -> {args.out}/ablation.md, "
          "results.json, comparisons.json")
    return 0


def add_bench(sub, methods: str) -> None:
    b = common.command(sub, "bench", "run the benchmark protocol and write results.json / .csv / .png", cmd_bench)
    b.add_argument("--methods", type=comma_list, default=["vpf"], help=f"comma-separated methods among {methods}")
    b.add_argument("--checkpoint", help="ERA checkpoint folder (for the era methods), or LABEL=DIR,LABEL=DIR to fly "
                                        "several checkpoints on the same episodes (one row each, named by LABEL)")
    b.add_argument("--paired", metavar="METHOD[,METHOD]",
                   help="also compare every other method with this one (or each of these), episode by episode "
                        "(success, collision and "
                        "collision steps per flight: differences with 95 %% intervals and a holds / does not hold / "
                        "inconclusive verdict)")
    b.add_argument("--models", help="baseline models, e.g. bc=DIR,ppo=DIR")
    b.add_argument("--forecast", type=comma_list, metavar="RUNG[,RUNG]",
                   help=f"the forecast the planner and ERA's check fly, among {', '.join(FORECASTS)} (default: tracked, "
                        "the world model; cv: the raw event list's); several: one row each, named METHOD:RUNG, on "
                        "the same episodes")
    b.add_argument("--warning-weights", type=positive_floats, metavar="W[,W]",
                   help="the planners' warning terms scaled by W (default: 1); several: one row each, named "
                        "METHOD:wW, on the same episodes")
    b.add_argument("--search-trigger", type=comma_list, metavar="T[,T]",
                   help="when the wide search of ERA's check runs, among contact (every retrieved candidate predicted "
                        "to touch) and warning (none predicted to keep out of warning range) (default: the "
                        "checkpoint's own); one row each, named METHOD:T, on the same episodes")
    b.add_argument("--sensing-radius", type=positive_floats, metavar="R[,R]",
                   help="the oracle sees the true state of what an event trigger of R metres would list (default: "
                        "everything); one row each, named oracle:Rm, on the same episodes")
    common.index(b, "retrieval index for ERA methods (default: the checkpoint's own)")
    add_flags(b, BenchConfig, {**BLOCKS_FLAG, **_PROTOCOL})
    common.workers(b)
    common.executor(b)
    add_flags(b, BenchConfig, _PERCEPTION)
    add_flags(b, WorldConfig, _DYNAMICS)
    b.add_argument("--scenario", help="run a user-written encounter (JSON) instead of the blocks")
    b.add_argument("--record", action="store_true",
                   help="also write every episode's flight (OUT/recordings/*.npz; `era replay` draws them)")
    add_flags(b, BenchConfig, _JITTER)
    common.out(b, "output folder")
    common.quiet(b)


def add_bench_world(sub) -> None:
    w = common.command(sub, "bench-world", "print the simulator's throughput in env-steps/s", cmd_bench_world)
    w.add_argument("--batch", type=positive_ints, default=[1, 256], help="comma-separated batch sizes")
    w.add_argument("--intruders", type=non_negative_int, default=param_default(measure, "intruders"),
                   help="active intruders per environment")
    w.add_argument("--steps", type=positive_int, default=param_default(measure, "steps"), help="steps per measurement")
    add_flags(w, WorldConfig, _DYNAMICS)
    add_flags(w, BenchConfig, _PERCEPTION)


def add_robustness(sub) -> None:
    rb = common.command(sub, "robustness", "every method on the fork, manoeuvre, pursuit and gust blocks under "
                        "imperfect perception and quadrotor dynamics: the robustness table and its bar chart",
                        cmd_robustness)
    rb.add_argument("--checkpoint", help="ERA checkpoint folder (adds era, era-paper and era-nocws, and the CWS "
                                         "diagnosis)")
    rb.add_argument("--models", help="baseline models, e.g. bc=DIR,ppo=DIR")
    rb.add_argument("--methods", type=comma_list, help="keep only these of the available methods (default: all)")
    add_flags(rb, RobustnessConfig, _ROBUSTNESS)
    common.workers(rb, RobustnessConfig)
    common.out(rb, "output folder")
    common.quiet(rb)


def add_ablate(sub) -> None:
    base = AblationConfig()
    ab = common.command(sub, "ablate", "every refinement or verification lever alone and together, on the powered "
                        "protocol (re-running resumes)", cmd_ablate)
    study = next(k for k, rows in ABLATION_STUDIES.items() if rows == base.rows)  # the config's default rows
    ab.add_argument("--study", choices=tuple(ABLATION_STUDIES), default=study,
                    help="the rows to run: " + "; ".join(f"{k}: {', '.join(v)}" for k, v in ABLATION_STUDIES.items()))
    ab.add_argument("--checkpoint", required=True,
                    help="the given ERA-0 the lever rows start from (e.g. the demo's era0); data rows pretrain as it was")
    add_flags(ab, base.refine, {"episodes": _ABLATE_REFINE["episodes"]})
    add_flags(ab, base.bench, _ABLATE_BENCH)
    add_flags(ab, base.refine, {k: _ABLATE_REFINE[k] for k in ("seed", "max_steps")})
    add_flags(ab, base.dataset, _ABLATE_DATA)
    add_flags(ab, base, _ABLATE)
    add_flags(ab, base.bench, BLOCKS_FLAG)
    common.workers(ab, base.bench)
    common.out(ab, "output folder; re-running the same command resumes it", force=False)
    common.quiet(ab)
