"""``era demo`` and ``era reproduce``: the whole pipeline, data to report, on embedded defaults or a profile."""

from __future__ import annotations

import argparse
import shutil
import time
from dataclasses import replace
from pathlib import Path

from era import machine
from era.artifacts.outputs import check_output
from era.cli import common
from era.cli.common import WORKERS_FLAG
from era.cli.flags import Flag, add_flags, comma_list, config_from_args, non_negative_int
from era.cli.methods import run_bench
from era.reproduce.config import DEMO, REPRODUCE_PROFILES
from era.reproduce.pipeline import EXPERIMENTS
from era.train.refine.config import refine_mode

_BENCH = {"episodes": Flag(positive=True),
          "max_steps": Flag("step limit per episode of the data set, its DAgger flights and the benchmark",
                            positive=True)}
_DATA = {"episodes": Flag(name="--dataset-episodes", positive=True)}
_PRETRAIN = {"epochs": Flag(positive=True), **common.BANK_FLAGS}


def cmd_demo(args: argparse.Namespace) -> int:
    from era.artifacts.io import write_text
    from era.train import dataset
    from era.train.build import build_and_save
    from era.train.dagger import dagger, in_fresh_process, pretrain_on
    from era.train.refine.run import refine

    out = check_output(args.out, "demo", args.force)
    for stale in ("dagger", "refine"):  # an earlier demo's (checked above): they would otherwise be resumed
        if (out / stale).is_dir():
            shutil.rmtree(out / stale)
    tic = time.perf_counter()
    rounds, n = args.dagger_rounds, args.refine_episodes
    stages = 3 + bool(rounds) + bool(n)
    stage = iter(range(1, stages + 1))
    print(f"ERA demo -> {out}\n[{next(stage)}/{stages}] expert data set ({args.dataset_episodes} VPF episodes)")
    data_cfg = config_from_args(DEMO.dataset, args, _DATA, max_steps=args.max_steps)
    ds = dataset.generate(data_cfg, workers=args.workers, progress=not args.quiet)
    dataset.save(ds, out / "expert.npz")
    engaged = int((ds.counts > 0).sum())
    print(f"      {len(ds)} pairs ({engaged} engaged) from {int(ds.episode_kept.sum())} "
          f"episodes kept of {len(ds.episode_kept)} ({int(ds.episode_reached.sum())} reached the goal)")
    print(f"[{next(stage)}/{stages}] pretraining ({args.epochs} epochs), bank and latent dynamics")
    ckpt_dir = out / "era0"
    pretrain_cfg = config_from_args(DEMO.pretrain, args, _PRETRAIN)
    _, result = build_and_save(ds, ckpt_dir, pretrain_cfg, progress=not args.quiet)
    r, f = result.report, result.report["final"]
    kept = f"{100 * r['bank_size'] / max(engaged, 1):.1f}%"  # of the engaged pairs: the condensed bank's share
    print(f"      held-out losses: metric {f['heldout_metric']:.4f}, imitation {f['heldout_imitation']:.4f}; "
          f"Pearson(latent distance, D_phys) {r['heldout_latent_dphys_pearson']:.3f}; bank {r['bank_size']} entries "
          f"({kept} of {engaged} engaged pairs)")
    checkpoints = {"ERA-0": str(ckpt_dir)}
    deployed, extra = "ERA-0", ""
    if rounds:
        print(f"[{next(stage)}/{stages}] DAgger, {rounds} round(s): fly the verified ERA on the data set's episodes, "
              "keep the decisions its forecast check corrected (labelled with what flew), pretrain anew with them")
        done = dagger(ckpt_dir, [out / "expert.npz"], rounds, data_cfg,
                      corrections_path=lambda i: out / "dagger" / f"corrections{i}.npz",
                      checkpoint_path=lambda i: out / "dagger" / f"round{i}",
                      build=lambda sets, path: in_fresh_process(pretrain_on, sets, path, pretrain_cfg,
                                                                not args.quiet),
                      workers=args.workers, progress=not args.quiet, log=lambda m: print(f"      {m}"))
        deployed = f"ERA-DAgger{rounds}"
        checkpoints[deployed] = str(done[-1].checkpoint)
        extra += (f"DAgger ({rounds} round(s)): "
                  + "; ".join(f"round {d.round} kept {d.pairs} corrections, bank {d.bank_size}" for d in done)
                  + f"; the deployed checkpoint is {Path(done[-1].checkpoint).relative_to(out)}/.\n\n")
    if n:
        rcfg = refine_mode("improved", episodes=n, save_every=n)
        start = checkpoints[deployed]
        print(f"[{next(stage)}/{stages}] online refinement of {deployed}, improved mode ({n} curriculum episodes; "
              "hindsight labels from the sensing-limited oracle, progress-aware growth, reliability gate, corrections "
              "from the verification)")
        eps = refine(start, rcfg, out / "refine", progress=not args.quiet)
        before = done[-1].bank_size if rounds else r["bank_size"]
        checkpoints[f"{deployed}+{n}"] = str(out / "refine" / f"ep{n:03d}")
        extra += (f"Online refinement of {deployed} (improved mode, {n} episodes): bank {before} -> "
                  f"{eps[-1]['bank_size']} entries; checkpoint refine/ep{n:03d}/, curves refine/training_dynamics.png."
                  "\n\n")
        print(f"      bank {before} -> {eps[-1]['bank_size']} entries -> {checkpoints[f'{deployed}+{n}']}")
    cfg = config_from_args(DEMO.bench, args, {**_BENCH, **WORKERS_FLAG})
    names = " and ".join(checkpoints)
    print(f"[{next(stage)}/{stages}] benchmark: {names} (verified retrieval) vs the VPF teacher and the planner on "
          f"{', '.join(cfg.blocks)} ({cfg.episodes} episodes each, {cfg.max_steps}-step limit, the same episodes for "
          "every method)")
    table = run_bench(["era", "vpf", "planner"], cfg, out, quiet=args.quiet,
                      checkpoint=",".join(f"{k}={v}" for k, v in checkpoints.items()), paired="vpf,planner")
    print(table)
    wall = time.perf_counter() - tic
    write_text(out / "report.md", (
        "# ERA demo\n\n"
        f"Expert data: {len(ds)} pairs ({engaged} with events) from "
        f"{int(ds.episode_kept.sum())} VPF episodes ({int(ds.episode_reached.sum())} of "
        f"{len(ds.episode_reached)} reached the goal; rule {ds.config.episode_rule!r}).\n\n"
        f"Pretraining ({args.epochs} epochs): held-out L_metric {f['heldout_metric']:.4f}, L_imitation "
        f"{f['heldout_imitation']:.4f}, Pearson(latent distance, D_phys) on held-out pairs "
        f"{r['heldout_latent_dphys_pearson']:.3f}. Knowledge bank: {r['bank_size']} expert entries "
        f"({kept} of the {engaged} engaged pairs: runs of at most "
        f"{pretrain_cfg.bank_every} steps condensed); "
        f"max singular value of Psi {r['psi_max_singular_value']:.4f}.\n\n"
        "![pretraining losses](era0/pretrain_losses.png)\n\n" + extra +
        f"## Benchmark: {names} against the VPF teacher and the planner\n\n```\n" + table + "```\n\n"
        "![rates](results.png)\n\n"
        f"Wall time: {wall:.0f} s. Rows: results.json / results.csv; checkpoints: "
        + ", ".join(f"{k}: {Path(v).relative_to(out)}/" for k, v in checkpoints.items()) + ".\n\n"
        + machine.made_on() + "\n"))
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
    add_flags(m, DEMO.bench, _BENCH)
    add_flags(m, DEMO.dataset, _DATA)
    add_flags(m, DEMO.pretrain, _PRETRAIN)
    m.add_argument("--refine-episodes", type=non_negative_int, default=DEMO.refine_episodes,
                   help="episodes of online refinement (improved mode) of the deployed checkpoint; the benchmark "
                        "then flies the refined one too (0: no refinement)")
    m.add_argument("--dagger-rounds", type=non_negative_int, default=DEMO.dagger_rounds,
                   help="DAgger rounds after pretraining: each flies the verified ERA, keeps the decisions its forecast "
                        "check corrected and pretrains anew with them; the last round's checkpoint is the one the demo "
                        "deploys and refines (0: ERA-0)")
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
