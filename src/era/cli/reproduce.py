"""``era demo`` and ``era reproduce``: the whole pipeline, data to report, on embedded defaults or a profile."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

from era.artifacts.outputs import check_output
from era.cli import common
from era.cli.common import WORKERS_FLAG
from era.cli.flags import Flag, add_flags, comma_list, config_from_args, non_negative_int
from era.cli.methods import run_bench
from era.eval.config import BenchConfig
from era.reproduce.config import REPRODUCE_PROFILES
from era.reproduce.pipeline import EXPERIMENTS
from era.train.config import DatasetConfig, PretrainConfig
from era.train.refine_config import DEMO_REFINE_EPISODES, refine_mode

_BENCH = {"episodes": Flag("benchmark episodes per block", positive=True)}
_DATA = {"episodes": Flag("teacher episodes", name="--dataset-episodes", positive=True)}
_PRETRAIN = {"epochs": Flag("pretraining epochs", positive=True)}


def cmd_demo(args: argparse.Namespace) -> int:
    from era.artifacts.io import write_text
    from era.train import dataset
    from era.train.build import build_and_save
    from era.train.refine import refine

    out = check_output(args.out, "demo", args.force)
    tic = time.perf_counter()
    stages = 4 if args.refine_episodes else 3
    print(f"ERA demo -> {out}\n[1/{stages}] expert data set ({args.dataset_episodes} VPF episodes)")
    ds = dataset.generate(config_from_args(DatasetConfig, args, _DATA), workers=args.workers, progress=not args.quiet)
    dataset.save(ds, out / "expert.npz")
    print(f"      {len(ds)} pairs ({int((ds.counts > 0).sum())} engaged) from {int(ds.episode_kept.sum())} "
          f"episodes kept of {len(ds.episode_kept)} ({int(ds.episode_reached.sum())} reached the goal)")
    print(f"[2/{stages}] pretraining ({args.epochs} epochs), bank and latent dynamics")
    ckpt_dir = out / "era0"
    _, result = build_and_save(ds, ckpt_dir, config_from_args(PretrainConfig, args, _PRETRAIN), progress=not args.quiet)
    r, f = result.report, result.report["final"]
    print(f"      held-out losses: metric {f['heldout_metric']:.4f}, imitation {f['heldout_imitation']:.4f}; "
          f"Pearson(latent distance, D_phys) {r['heldout_latent_dphys_pearson']:.3f}; bank {r['bank_size']}")
    checkpoints = {"ERA-0": str(ckpt_dir)}
    refined = ""
    if args.refine_episodes:
        n = args.refine_episodes
        rcfg = refine_mode("improved", episodes=n, save_every=n)
        print(f"[3/{stages}] online refinement, improved mode ({n} curriculum episodes; hindsight labels from the "
              "sensing-limited oracle, progress-aware growth, reliability gate, corrections from the verification)")
        eps = refine(str(ckpt_dir), rcfg, out / "refine", progress=not args.quiet)
        checkpoints[f"ERA-{n}"] = str(out / "refine" / f"ep{n:03d}")
        refined = (f"Online refinement (improved mode, {n} episodes): bank {r['bank_size']} -> "
                   f"{eps[-1]['bank_size']} entries; checkpoint refine/ep{n:03d}/, curves refine/training_dynamics.png."
                   "\n\n")
        print(f"      bank {r['bank_size']} -> {eps[-1]['bank_size']} entries -> {checkpoints[f'ERA-{n}']}")
    cfg = config_from_args(BenchConfig, args, {**_BENCH, **WORKERS_FLAG})
    names = " and ".join(checkpoints)
    print(f"[{stages}/{stages}] benchmark: {names} (verified retrieval) vs the VPF teacher and the planner on "
          f"{', '.join(cfg.blocks)} ({cfg.episodes} episodes each, {cfg.max_steps}-step limit, the same episodes for "
          "every method)")
    table = run_bench(["era", "vpf", "planner"], cfg, out, quiet=args.quiet,
                      checkpoint=",".join(f"{k}={v}" for k, v in checkpoints.items()), paired="vpf,planner")
    print(table)
    wall = time.perf_counter() - tic
    write_text(out / "report.md", (
        "# ERA demo\n\n"
        f"Expert data: {len(ds)} pairs ({int((ds.counts > 0).sum())} with events) from "
        f"{int(ds.episode_kept.sum())} VPF episodes ({int(ds.episode_reached.sum())} of "
        f"{len(ds.episode_reached)} reached the goal; rule {ds.config.episode_rule!r}).\n\n"
        f"Pretraining ({args.epochs} epochs): held-out L_metric {f['heldout_metric']:.4f}, L_imitation "
        f"{f['heldout_imitation']:.4f}, Pearson(latent distance, D_phys) on held-out pairs "
        f"{r['heldout_latent_dphys_pearson']:.3f}. Knowledge bank: {r['bank_size']} expert entries; "
        f"max singular value of Psi {r['psi_max_singular_value']:.4f}.\n\n"
        "![pretraining losses](era0/pretrain_losses.png)\n\n" + refined +
        f"## Benchmark: {names} against the VPF teacher and the planner\n\n```\n" + table + "```\n\n"
        "![rates](results.png)\n\n"
        f"Wall time: {wall:.0f} s. Rows: results.json / results.csv; checkpoints: "
        + ", ".join(f"{k}: {Path(v).relative_to(out)}/" for k, v in checkpoints.items()) + ".\n"))
    print(f"report -> {out}/report.md ({wall:.0f} s)")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from era.reproduce.config import reproduce_profile
    from era.reproduce.pipeline import reproduce

    cfg = reproduce_profile(args.profile)
    if args.workers is not None:
        cfg = replace(cfg, bench=replace(cfg.bench, workers=args.workers))
    only = tuple(args.only) if args.only else None
    check_output(args.out, "reproduce")
    result = reproduce(cfg, args.out, backend=args.executor, address=args.address, only=only, progress=not args.quiet,
                       report_only=args.report_only)
    print(f"ran {len(result.ran)} stage(s) ({', '.join(result.ran) or 'none'}), "
          f"skipped {len(result.skipped)} already done; {result.wall_s:.0f} s")
    if result.report is not None:
        print(f"report -> {result.report} and {result.report.with_suffix('.html')}")
    return 0


def add_demo(sub) -> None:
    m = common.command(sub, "demo", "the main job on embedded defaults (report under runs/demo)", cmd_demo)
    common.out(m, "output folder", required=False, default="runs/demo")
    add_flags(m, BenchConfig, _BENCH)
    add_flags(m, DatasetConfig, _DATA)
    add_flags(m, PretrainConfig, _PRETRAIN)
    m.add_argument("--refine-episodes", type=non_negative_int, default=DEMO_REFINE_EPISODES,
                   help="episodes of online refinement (improved mode) after pretraining; the benchmark then flies "
                        "ERA-0 and the refined checkpoint (0: no refinement)")
    common.workers(m)
    common.quiet(m)


def add_reproduce(sub) -> None:
    rp = common.command(sub, "reproduce", "every table and figure of the paper, side by side with it "
                        "(report.md/.html)", cmd_reproduce)
    rp.add_argument("--profile", default="quick", choices=list(REPRODUCE_PROFILES),
                    help="quick (about an hour on 2 cores), full (the paper's protocol, the powered table, robustness and "
                         "the ablation: several hours) or tiny (the tests' "
                         "size)")
    common.out(rp, "output folder; re-running the same command resumes it", required=False,
               default="runs/reproduce", force=False)
    rp.add_argument("--only", type=comma_list, help=f"comma-separated experiments among {', '.join(EXPERIMENTS)}")
    rp.add_argument("--report-only", action="store_true",
                    help="run nothing: write report.md / report.html from the experiments finished so far (each "
                         "unfinished one says so), e.g. while a long profile is still running")
    common.executor(rp)
    rp.add_argument("--workers", type=non_negative_int, help="local worker processes (0: every core)")
    common.quiet(rp)
