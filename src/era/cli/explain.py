"""``era explain``, ``replay``, ``validate`` and ``fidelity``: looking inside a checkpoint's decisions."""

from __future__ import annotations

import argparse
import time

from era import __version__
from era.artifacts.outputs import check_output
from era.cli import common
from era.cli.common import BLOCKS_FLAG, WORKERS_FLAG
from era.cli.flags import (
    Flag,
    add_flags,
    comma_list,
    config_from_args,
    non_negative_int,
    non_negative_ints,
    param_default,
    positive_int,
)
from era.errors import InputError
from era.eval.config import BenchConfig
from era.eval.explain import explain_episode
from era.eval.fidelity import measure_fidelity
from era.eval.validate import validate
from era.train.config import DATASET_TEACHERS, DatasetConfig
from era.world.spawners.config import PROFILES

#: The protocol of the one episode explain and replay fly.
_EPISODE = {"seed": Flag(), "max_steps": Flag(positive=True)}
#: ``era fidelity --teacher``: a data set's teacher, here the one ERA is compared with.
_FIDELITY_TEACHER = {"teacher": Flag("the teacher to compare with", choices=DATASET_TEACHERS)}


def cmd_explain(args: argparse.Namespace) -> int:
    from era.controllers.registry import make_controller
    from era.eval.explain import write_explanation
    from era.world.scenario import load_scenario

    check_output(args.out, "explain", args.force)
    block = common.one_block(args.blocks)
    scenario = load_scenario(args.scenario) if args.scenario else None
    ctrl = make_controller(args.method, checkpoint=args.checkpoint)
    cfg = config_from_args(BenchConfig, args, _EPISODE)
    ex = explain_episode(ctrl, cfg, block, args.episode, args.steps, args.n_steps, scenario=scenario)
    where = f"scenario {args.scenario}" if scenario else f"block {block}"
    text = write_explanation(ex, args.out, {"checkpoint": args.checkpoint, "method": args.method,
                                           "block": None if scenario else block, "scenario": args.scenario,
                                           "episode": args.episode, "seed": args.seed})
    print(f"episode {args.episode} of {where}: {'reached the goal' if ex.record.reached else 'did not reach the goal'}"
          f" in {ex.record.steps} steps; explaining steps {ex.steps}\n")
    print(text or "no engaged step to explain")
    print(f"\ntraces -> {args.out}/explain.json, figure -> {args.out}/explain.png, "
          f"flight -> {args.out}/recording.npz, {args.out}/replay.html")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from era.eval.protocol import record_methods
    from era.eval.recording import Recording
    from era.eval.replay.page import write_replay

    out = check_output(args.out, "replay", args.force)
    if args.recordings:
        if args.checkpoint or args.scenario:
            raise InputError("recordings: give recordings, or --checkpoint with --scenario / --blocks, not both")
        recordings = [Recording.load(p) for p in args.recordings]
        source = {"recordings": [str(p) for p in args.recordings]}
    else:
        if not args.checkpoint and any(m.startswith("era") for m in args.methods):
            raise InputError("--checkpoint: needed to run ERA (or pass RECORDING files)")
        from era.world.scenario import load_scenario

        scenario = load_scenario(args.scenario) if args.scenario else None
        block = None if scenario else common.one_block(args.blocks)
        cfg = config_from_args(BenchConfig, args, _EPISODE)
        recordings = record_methods(args.methods, cfg, block, args.episode, scenario,
                                    {"checkpoint": args.checkpoint}, out / "recordings")
        source = {"checkpoint": args.checkpoint, "methods": args.methods, "block": block, "scenario": args.scenario,
                  "episode": args.episode, "seed": args.seed}
    page = write_replay(recordings, out, {"era_version": __version__, **source})
    for r in recordings:
        print(f"  {r.name}: {r.steps} steps, {'reached the goal' if r.meta.get('reached') else 'did not reach the goal'}"
              f", {int((r.arrays['outcome'] == 1).sum())} warning and {int((r.arrays['outcome'] == 2).sum())} "
              f"collision steps")
    print(f"replay -> {page} ({page.stat().st_size / 1e6:.1f} MB, opens offline)")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from era.eval.validate import write_validation
    from era.retrieval.checkpoint import load

    check_output(args.out, "validate", args.force)
    block = common.one_block(args.blocks)
    v = validate(load(args.checkpoint), block, args.seed, args.max_steps)
    write_validation(v, args.out, {"checkpoint": args.checkpoint, "block": block, "seed": args.seed})
    fmt = lambda x, f: "n/a" if x is None else format(x, f)  # noqa: E731
    print(f"held-out {block} episode (protocol seed {args.seed}): {v.steps} steps, {v.transitions} with retrieval")
    print(f"  one-step latent MSE {fmt(v.mse, '.4g')} (per dimension), latent variance {fmt(v.latent_variance, '.4g')}, "
          f"explained variance {fmt(v.explained_variance, '.1%')}")
    print(f"  ΔV < 0 on {fmt(v.negative_delta_v_fraction, '.1%')} of those steps")
    print(f"figure -> {args.out}/validate.png, numbers -> {args.out}/validate.json")
    return 0


def cmd_fidelity(args: argparse.Namespace) -> int:
    from era.eval.fidelity import format_fidelity, write_fidelity
    from era.retrieval.checkpoint import load

    check_output(args.out, "fidelity", args.force)
    for b in args.blocks:
        if b not in PROFILES:
            raise InputError(f"--blocks: {b!r} is not one of {', '.join(PROFILES)}")
    tic = time.perf_counter()
    report = measure_fidelity(load(args.checkpoint), tuple(args.blocks), args.episodes, args.seed, args.max_steps,
                              args.teacher, workers=args.workers, progress=not args.quiet)
    report["checkpoint"] = args.checkpoint
    report["wall_s"] = round(time.perf_counter() - tic, 2)
    write_fidelity(report, args.out)
    print(format_fidelity(report))
    print(f"-> {args.out}/fidelity.json, fidelity.txt, fidelity.png")
    return 0


def _episode(p: argparse.ArgumentParser) -> None:
    p.add_argument("--episode", type=non_negative_int, default=0, help="benchmark episode index in the block")


def add_explain(sub) -> None:
    x = common.command(sub, "explain", "print and draw the traces of chosen steps of an ERA episode", cmd_explain)
    x.add_argument("--checkpoint", required=True, help="ERA checkpoint folder")
    common.out(x, "output folder (explain.json, explain.png)")
    x.add_argument("--method", default="era", help="an ERA method: era, era-nocws, era-nofilter")
    common.blocks(x, True, [param_default(explain_episode, "block")])
    _episode(x)
    add_flags(x, BenchConfig, _EPISODE)
    x.add_argument("--steps", type=non_negative_ints, default=None,
                   help="comma-separated steps to explain (default: informative ones)")
    x.add_argument("--n-steps", type=positive_int, default=param_default(explain_episode, "n_steps"),
                   help="how many steps to pick when --steps is not given")
    x.add_argument("--scenario", help="explain a user-written encounter (JSON) instead of a block's episode")


def add_replay(sub, methods: str) -> None:
    y = common.command(sub, "replay", "a self-contained 3-D replay page (replay.html) of recorded or freshly run "
                       "flights", cmd_replay)
    y.add_argument("recordings", nargs="*", metavar="RECORDING",
                   help="recordings (.npz from `era bench --record` / `era explain`) to show together")
    y.add_argument("--checkpoint", help="instead of recordings: run the episode with this ERA checkpoint")
    y.add_argument("--methods", type=comma_list, default=["era", "vpf"],
                   help=f"with --checkpoint: comma-separated methods on the same seed, among {methods}")
    common.blocks(y, True, ["medium"])
    _episode(y)
    y.add_argument("--scenario", help="with --checkpoint: a user-written encounter (JSON) instead of the block")
    add_flags(y, BenchConfig, _EPISODE)
    common.out(y, "output folder (replay.html, replay.json; recordings/ for episodes run here)")


def add_validate(sub) -> None:
    v = common.command(sub, "validate", "latent transition fidelity and contraction on a held-out episode",
                       cmd_validate)
    v.add_argument("--checkpoint", required=True, help="ERA checkpoint folder")
    common.out(v, "output folder (validate.json, validate.png)")
    common.blocks(v, True, [param_default(validate, "block")])
    v.add_argument("--seed", type=non_negative_int, default=param_default(validate, "seed"),
                   help="protocol seed of the held-out episode")
    add_flags(v, BenchConfig, {"max_steps": _EPISODE["max_steps"]})


def add_fidelity(sub) -> None:
    fi = common.command(sub, "fidelity", "ERA's retrieved residual against its teacher's on held-out teacher flights",
                        cmd_fidelity)
    fi.add_argument("--checkpoint", required=True, help="ERA checkpoint folder")
    common.out(fi, "output folder (fidelity.json, fidelity.txt, fidelity.png)")
    add_flags(fi, BenchConfig, BLOCKS_FLAG)
    fi.add_argument("--episodes", type=positive_int, default=param_default(measure_fidelity, "episodes"),
                    help="held-out teacher episodes per block")
    fi.add_argument("--seed", type=non_negative_int, default=param_default(measure_fidelity, "seed"),
                    help="seed of the held-out episodes (named fidelity/BLOCK: no data set or benchmark uses them)")
    add_flags(fi, BenchConfig, {"max_steps": Flag(positive=True)})
    add_flags(fi, DatasetConfig, _FIDELITY_TEACHER)
    add_flags(fi, BenchConfig, WORKERS_FLAG)
    common.quiet(fi)
