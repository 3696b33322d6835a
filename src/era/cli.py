"""The ``era`` command (DESIGN §8). Every subcommand has ``--help``; bad usage or bad input
exits non-zero with one line on stderr."""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

from . import __version__
from .config import (
    DEFAULT_PPO_TIMESTEPS,
    INDEX_KINDS,
    PROFILES,
    REPRODUCE_PROFILES,
    BCConfig,
    BenchConfig,
    DatasetConfig,
    PPOConfig,
    PretrainConfig,
    RefineConfig,
    to_dict,
)
from .errors import EraError, InputError
from .reproduce.pipeline import EXPERIMENTS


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


def parse_models(text: str | None) -> dict[str, str]:
    """``bc=DIR,ppo=DIR`` -> ``{"bc": "DIR", "ppo": "DIR"}``."""
    models = {}
    for item in _list(text or ""):
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise InputError(f"--models: expected METHOD=DIR pairs, got {item!r}")
        models[name.strip()] = path.strip()
    return models


def method_options(methods: list[str], checkpoint: str | None, models: dict[str, str] | None = None,
                   backend: str | None = None) -> dict[str, dict]:
    """Controller options per method: ERA methods take the checkpoint (and a retrieval backend
    override), BC and PPO their model."""
    opts: dict[str, dict] = {m: {"checkpoint": checkpoint, "backend": backend}
                             for m in methods if m.startswith("era") and checkpoint}
    for m, path in (models or {}).items():
        opts.setdefault(m, {})["model"] = path
    return opts


def run_bench(methods: list[str], cfg: BenchConfig, out: Path, scenario_path: str | None = None,
              quiet: bool = False, checkpoint: str | None = None, models: dict[str, str] | None = None,
              backend: str | None = None) -> str:
    """Run the benchmark, write results under ``out`` and return the printed table."""
    from .bench.protocol import run_benchmark
    from .bench.report import format_table, write_results
    from .world.scenario import load_scenario

    scenario = load_scenario(scenario_path) if scenario_path else None
    tic = time.perf_counter()
    result = run_benchmark(methods, cfg, method_options(methods, checkpoint, models, backend), scenario=scenario,
                           progress=not quiet)
    meta = {"era_version": __version__, "methods": methods, "config": to_dict(cfg),
            "scenario": scenario_path, "checkpoint": checkpoint, "models": models, "backend": backend,
            "wall_s": round(time.perf_counter() - tic, 2)}
    write_results(result, out, meta)
    table = format_table(result.rows)
    if scenario is not None:
        clear = "\n".join(f"  {r['method']}: min clearance per episode "
                          + ", ".join("-" if c is None else f"{c:.3f}" for c in r["min_clearance"])
                          for r in result.rows)
        table += clear + "\n"
    return table


def cmd_bench(args: argparse.Namespace) -> int:
    table = run_bench(args.methods, _bench_config(args), Path(args.out), args.scenario, args.quiet, args.checkpoint,
                      parse_models(args.models), args.backend)
    print(table)
    print(f"results -> {args.out}/results.json, results.csv, results.png")
    return 0


def cmd_pretrain(args: argparse.Namespace) -> int:
    from . import checkpoint, dataset
    from .pretrain import build_checkpoint, write_loss_curves, write_report

    ds = dataset.load(args.data)
    cfg = PretrainConfig(epochs=args.epochs, seed=args.seed)
    tic = time.perf_counter()
    ckpt, result = build_checkpoint(ds, cfg, progress=not args.quiet, fraction=args.fraction)
    checkpoint.save(ckpt, args.out)
    write_loss_curves(result.history, args.out)
    write_report(result.report, args.out)
    r, f = result.report, result.report["final"]
    print(f"pretrained in {time.perf_counter() - tic:.1f} s on {r['train_pairs']} pairs "
          f"({r['heldout_pairs']} held out) -> {args.out}")
    print(f"  final losses: train {f['train_loss']:.4f} (metric {f['train_metric']:.4f}, imitation "
          f"{f['train_imitation']:.4f}); held-out {f['heldout_loss']:.4f} (metric {f['heldout_metric']:.4f}, "
          f"imitation {f['heldout_imitation']:.4f})")
    corr = r["heldout_latent_dphys_pearson"]
    print(f"  held-out Pearson(latent distance, D_phys) = {corr:.3f}" if corr is not None else
          "  held-out correlation: undefined")
    print(f"  bank {r['bank_size']} entries, tau {r['tau']:.4g}, max singular value of Psi "
          f"{r['psi_max_singular_value']:.4f}, one-step latent MSE {r['dynamics_one_step_mse']:.4g}, "
          f"bank actions the filter would reject {r['bank_own_action_rejected_fraction']:.1%}")
    return 0


def cmd_explain(args: argparse.Namespace) -> int:
    from .controllers import make_controller
    from .explain import explain_episode, write_explanation

    ctrl = make_controller(args.method, checkpoint=args.checkpoint)
    cfg = BenchConfig(seed=args.seed, max_steps=args.max_steps)
    ex = explain_episode(ctrl, cfg, args.block, args.episode, args.steps, args.n_steps)
    text = write_explanation(ex, args.out, {"checkpoint": args.checkpoint, "method": args.method,
                                           "block": args.block, "episode": args.episode, "seed": args.seed})
    print(f"episode {args.episode} of block {args.block}: {'reached the goal' if ex.record.reached else 'did not reach the goal'}"
          f" in {ex.record.steps} steps; explaining steps {ex.steps}\n")
    print(text or "no engaged step to explain")
    print(f"\ntraces -> {args.out}/explain.json, figure -> {args.out}/explain.png")
    return 0


def cmd_train_bc(args: argparse.Namespace) -> int:
    from . import dataset
    from .train.bc import save_bc, train_bc

    cfg = BCConfig(epochs=args.epochs, seed=args.seed, fraction=args.fraction)
    ds = dataset.load(args.data)
    tic = time.perf_counter()
    policy, history = train_bc(ds, cfg, progress=not args.quiet)
    save_bc(policy, history, args.out)
    f = history[-1]
    print(f"BC ({cfg.fraction:.0%} of the expert episodes, {policy.meta['pairs']} pairs) trained in "
          f"{time.perf_counter() - tic:.1f} s: train loss {f['train_loss']:.4f}, held-out {f['heldout_loss']:.4f}"
          f" -> {args.out}")
    return 0


def cmd_train_ppo(args: argparse.Namespace) -> int:
    from .train.ppo import train_ppo

    cfg = PPOConfig(timesteps=args.timesteps, seed=args.seed, n_envs=args.envs)
    tic = time.perf_counter()
    result = train_ppo(cfg, args.out, progress=not args.quiet)
    wall = time.perf_counter() - tic
    last = result["curve"][-1] if result["curve"] else {}
    print(f"PPO trained for {cfg.timesteps:,} timesteps in {wall / 60:.1f} min ({cfg.timesteps / wall:,.0f} steps/s)"
          f" -> {args.out}; last evaluation: reward {last.get('eval_reward')}, success {last.get('eval_success_rate')}")
    return 0


def cmd_refine(args: argparse.Namespace) -> int:
    from .refine import refine

    cfg = RefineConfig(episodes=args.episodes, save_every=args.save_every, seed=args.seed, max_steps=args.max_steps,
                       use_rphys=not args.no_rphys, capacity=args.capacity, replacement=args.replacement)
    tic = time.perf_counter()
    episodes = refine(args.checkpoint, cfg, args.out, progress=not args.quiet)
    print(f"refined {len(episodes)} episodes in {time.perf_counter() - tic:.1f} s -> {args.out}")
    for e in episodes:
        if e["episode"] % cfg.save_every == cfg.save_every - 1 or e["episode"] == len(episodes) - 1:
            print(f"  after episode {e['episode'] + 1:>4}: bank {e['bank_size']}, difficulty {e['difficulty']:.2f} "
                  f"({e['profile']}), last success {e['success_rate'] or 0:.3f}")
    print(f"checkpoints {args.out}/ep000 ... ; log {args.out}/transitions.sqlite; "
          f"{args.out}/training.csv, training_dynamics.png")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from .checkpoint import load
    from .validate import validate, write_validation

    v = validate(load(args.checkpoint), args.block, args.seed, args.max_steps)
    write_validation(v, args.out, {"checkpoint": args.checkpoint, "block": args.block, "seed": args.seed})
    fmt = lambda x, f: "n/a" if x is None else format(x, f)  # noqa: E731
    print(f"held-out {args.block} episode (protocol seed {args.seed}): {v.steps} steps, {v.transitions} with retrieval")
    print(f"  one-step latent MSE {fmt(v.mse, '.4g')} (per dimension), latent variance {fmt(v.latent_variance, '.4g')}, "
          f"explained variance {fmt(v.explained_variance, '.1%')}")
    print(f"  ΔV < 0 on {fmt(v.negative_delta_v_fraction, '.1%')} of those steps")
    print(f"figure -> {args.out}/validate.png, numbers -> {args.out}/validate.json")
    return 0


def cmd_latency(args: argparse.Namespace) -> int:
    from .bench.latency import format_latency, measure_latency, write_latency
    from .checkpoint import load

    ckpt = load(args.checkpoint, backend=args.backend)
    report = measure_latency(ckpt, tuple(args.batch), args.threads, batch_threads=args.batch_threads)
    report["checkpoint"] = args.checkpoint
    write_latency(report, args.out)
    print(format_latency(report))
    print(f"-> {args.out}/latency.json")
    return 0


def cmd_scale(args: argparse.Namespace) -> int:
    from .bench.scale import format_scale, measure_scale, write_scale
    from .checkpoint import load

    ckpt = Path(args.checkpoint)
    siblings = sorted((p for p in ckpt.parent.glob("ep[0-9][0-9][0-9]*") if (p / "manifest.json").is_file()),
                      key=lambda p: int(p.name[2:]))
    paths = siblings if ckpt in siblings else [ckpt]
    banks = [(p.name, load(p).bank) for p in paths]
    rows = measure_scale(banks, tuple(args.sizes), tuple(args.backends), progress=not args.quiet)
    write_scale(rows, paths, args.out)
    print(format_scale(rows))
    print(f"-> {args.out}/scale.json, scale.png")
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
    from . import checkpoint, dataset
    from .io import write_text
    from .pretrain import build_checkpoint, write_loss_curves, write_report

    out = Path(args.out)
    tic = time.perf_counter()
    print(f"ERA demo -> {out}\n[1/3] expert data set ({args.dataset_episodes} VPF episodes)")
    ds = dataset.generate(DatasetConfig(episodes=args.dataset_episodes), workers=args.workers, progress=not args.quiet)
    dataset.save(ds, out / "expert.npz")
    print(f"      {len(ds)} pairs ({int((ds.counts > 0).sum())} engaged) from "
          f"{int(ds.episode_kept.sum())}/{len(ds.episode_kept)} goal-reaching episodes")
    print(f"[2/3] pretraining ({args.epochs} epochs), bank and latent dynamics")
    ckpt, result = build_checkpoint(ds, PretrainConfig(epochs=args.epochs), progress=not args.quiet)
    ckpt_dir = out / "era0"
    checkpoint.save(ckpt, ckpt_dir)
    write_loss_curves(result.history, ckpt_dir)
    write_report(result.report, ckpt_dir)
    r, f = result.report, result.report["final"]
    print(f"      held-out losses: metric {f['heldout_metric']:.4f}, imitation {f['heldout_imitation']:.4f}; "
          f"Pearson(latent distance, D_phys) {r['heldout_latent_dphys_pearson']:.3f}; bank {r['bank_size']}")
    cfg = BenchConfig(episodes=args.episodes, workers=args.workers)
    print(f"[3/3] benchmark: ERA-0 vs VPF on {', '.join(cfg.blocks)} ({cfg.episodes} episodes each, "
          f"{cfg.max_steps}-step limit)")
    table = run_bench(["era", "vpf"], cfg, out, quiet=args.quiet, checkpoint=str(ckpt_dir))
    print(table)
    wall = time.perf_counter() - tic
    write_text(out / "report.md", (
        "# ERA demo\n\n"
        f"Expert data: {len(ds)} pairs ({int((ds.counts > 0).sum())} with events) from "
        f"{int(ds.episode_kept.sum())} goal-reaching VPF episodes.\n\n"
        f"Pretraining ({args.epochs} epochs): held-out L_metric {f['heldout_metric']:.4f}, L_imitation "
        f"{f['heldout_imitation']:.4f}, Pearson(latent distance, D_phys) on held-out pairs "
        f"{r['heldout_latent_dphys_pearson']:.3f}. Knowledge bank: {r['bank_size']} expert entries; "
        f"max singular value of Psi {r['psi_max_singular_value']:.4f}.\n\n"
        "![pretraining losses](era0/pretrain_losses.png)\n\n"
        "## Benchmark (DESIGN §6): ERA-0 against the VPF teacher\n\n```\n" + table + "```\n\n"
        "![rates](results.png)\n\n"
        f"Wall time: {wall:.0f} s. Rows: results.json / results.csv; checkpoint: era0/.\n"))
    print(f"report -> {out}/report.md ({wall:.0f} s)")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .config import reproduce_profile
    from .reproduce.pipeline import reproduce

    cfg = reproduce_profile(args.profile)
    if args.workers is not None:
        cfg = replace(cfg, bench=replace(cfg.bench, workers=args.workers))
    only = tuple(args.only) if args.only else None
    result = reproduce(cfg, args.out, backend=args.backend, address=args.address, only=only, progress=not args.quiet)
    print(f"ran {len(result.ran)} stage(s) ({', '.join(result.ran) or 'none'}), "
          f"skipped {len(result.skipped)} already done; {result.wall_s:.0f} s")
    if result.report is not None:
        print(f"report -> {result.report} and {result.report.with_suffix('.html')}")
    return 0


def cmd_soak(args: argparse.Namespace) -> int:
    from .soak import format_soak, soak

    result = soak(args.checkpoint, args.episodes, args.out, capacity=args.capacity, seed=args.seed,
                  max_steps=args.max_steps, progress=not args.quiet)
    print(format_soak(result))
    print(f"-> {args.out}/soak.json, soak.png")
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
    b.add_argument("--backend", choices=list(INDEX_KINDS), help="ERA retrieval backend override")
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

    t = sub.add_parser("pretrain", help="pretrain the encoder, build the bank, fit the latent dynamics")
    t.add_argument("--data", required=True, help="expert data set from `era dataset`")
    t.add_argument("--out", required=True, help="checkpoint directory")
    t.add_argument("--epochs", type=_positive_int, default=PretrainConfig.epochs)
    t.add_argument("--seed", type=_non_negative_int, default=PretrainConfig.seed)
    t.add_argument("--fraction", type=float, default=1.0, help="share of the expert episodes to use (0, 1]")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_pretrain)

    x = sub.add_parser("explain", help="print and draw the traces of chosen steps of an ERA episode")
    x.add_argument("--checkpoint", required=True)
    x.add_argument("--out", required=True)
    x.add_argument("--method", default="era", help="era, era-nocws, ...")
    x.add_argument("--block", default="medium", choices=list(PROFILES))
    x.add_argument("--episode", type=_non_negative_int, default=0)
    x.add_argument("--seed", type=_non_negative_int, default=BenchConfig.seed)
    x.add_argument("--max-steps", type=_positive_int, default=BenchConfig.max_steps)
    x.add_argument("--steps", type=lambda t: [_non_negative_int(v) for v in _list(t)], default=None,
                   help="comma-separated steps to explain (default: informative ones)")
    x.add_argument("--n-steps", type=_positive_int, default=3)
    x.set_defaults(func=cmd_explain)

    c = sub.add_parser("train-bc", help="train the behavioural-cloning baseline on the expert data")
    c.add_argument("--data", required=True)
    c.add_argument("--out", required=True, help="model directory")
    c.add_argument("--fraction", type=float, default=1.0, help="share of the expert episodes (0, 1]")
    c.add_argument("--epochs", type=_positive_int, default=30)
    c.add_argument("--seed", type=_non_negative_int, default=0)
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=cmd_train_bc)

    o = sub.add_parser("train-ppo", help="train the PPO baseline (stable-baselines3) under the curriculum")
    o.add_argument("--timesteps", type=_positive_int, default=DEFAULT_PPO_TIMESTEPS,
                   help=f"training budget (default {DEFAULT_PPO_TIMESTEPS:,}: about an hour on 2 cores)")
    o.add_argument("--envs", type=_positive_int, default=4, help="vectorised environments")
    o.add_argument("--seed", type=_non_negative_int, default=0)
    o.add_argument("--out", required=True, help="model directory")
    o.add_argument("--quiet", action="store_true")
    o.set_defaults(func=cmd_train_ppo)

    r = sub.add_parser("refine", help="online refinement under the adversarial curriculum (resumable)")
    r.add_argument("--checkpoint", required=True, help="the checkpoint to start from (e.g. from `era pretrain`)")
    r.add_argument("--episodes", type=_non_negative_int, default=RefineConfig.episodes)
    r.add_argument("--save-every", type=_positive_int, default=RefineConfig.save_every)
    r.add_argument("--seed", type=_non_negative_int, default=RefineConfig.seed)
    r.add_argument("--max-steps", type=_positive_int, default=RefineConfig.max_steps)
    r.add_argument("--no-rphys", action="store_true", help="never update Psi (the paper's w/o R_phys ablation)")
    r.add_argument("--capacity", type=_positive_int, default=None, help="bank capacity (least reliable replaced)")
    r.add_argument("--replacement", choices=["least-reliable", "fifo", "nearest"], default="nearest",
                   help="which entry a full bank gives up")
    r.add_argument("--out", required=True, help="run directory (re-running the same command resumes)")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=cmd_refine)

    v = sub.add_parser("validate", help="latent transition fidelity and contraction on a held-out episode")
    v.add_argument("--checkpoint", required=True)
    v.add_argument("--out", required=True)
    v.add_argument("--block", default="extreme", choices=list(PROFILES))
    v.add_argument("--seed", type=_non_negative_int, default=12345, help="protocol seed of the held-out episode")
    v.add_argument("--max-steps", type=_positive_int, default=BenchConfig.max_steps)
    v.set_defaults(func=cmd_validate)

    la = sub.add_parser("latency", help="per-stage decision latency (Table IV) and static footprint")
    la.add_argument("--checkpoint", required=True)
    la.add_argument("--out", required=True)
    la.add_argument("--backend", default="hnsw", choices=list(INDEX_KINDS), help="retrieval backend to deploy with")
    la.add_argument("--batch", type=lambda t: [_positive_int(x) for x in _list(t)], default=[1, 256])
    la.add_argument("--threads", type=_positive_int, default=1, help="threads for single decisions")
    la.add_argument("--batch-threads", type=_positive_int, default=os.cpu_count() or 1,
                    help="threads for batched decisions (default: every core)")
    la.set_defaults(func=cmd_latency)

    sc = sub.add_parser("scale", help="bank size vs memory, retrieval latency and recall (Table V, Fig. 9)")
    sc.add_argument("--checkpoint", required=True, help="a checkpoint; its sibling ep* checkpoints are included")
    sc.add_argument("--out", required=True)
    sc.add_argument("--sizes", type=lambda t: [_positive_int(x) for x in _list(t)], default=[100_000, 300_000, 1_000_000],
                    help="synthetic bank sizes grown from the last checkpoint's bank")
    sc.add_argument("--backends", type=_list, default=["exact", "hnsw", "ivf"])
    sc.add_argument("--quiet", action="store_true")
    sc.set_defaults(func=cmd_scale)

    w = sub.add_parser("bench-world", help="print the simulator's throughput in env-steps/s")
    w.add_argument("--batch", type=lambda t: [_positive_int(x) for x in _list(t)], default=[1, 256],
                   help="comma-separated batch sizes")
    w.add_argument("--intruders", type=_non_negative_int, default=22)
    w.add_argument("--steps", type=_positive_int, default=400)
    w.set_defaults(func=cmd_bench_world)

    m = sub.add_parser("demo", help="the main job on embedded defaults (report under runs/demo)")
    m.add_argument("--out", default="runs/demo")
    m.add_argument("--episodes", type=_positive_int, default=BenchConfig.episodes, help="benchmark episodes per block")
    m.add_argument("--dataset-episodes", type=_positive_int, default=DatasetConfig.episodes)
    m.add_argument("--epochs", type=_positive_int, default=PretrainConfig.epochs)
    m.add_argument("--workers", type=_non_negative_int, default=0)
    m.add_argument("--quiet", action="store_true")
    m.set_defaults(func=cmd_demo)
    rp = sub.add_parser("reproduce", help="every table and figure of the paper, side by side with it (report.md/.html)")
    rp.add_argument("--profile", default="quick", choices=list(REPRODUCE_PROFILES),
                    help="quick (<= 20 min here), full (the paper's protocol) or tiny (the tests' size)")
    rp.add_argument("--out", default="runs/reproduce", help="output folder; a re-run resumes it")
    rp.add_argument("--only", type=_list, help=f"comma-separated experiments: {', '.join(EXPERIMENTS)}")
    rp.add_argument("--backend", default="local", choices=["local", "ray"], help="where tasks run")
    rp.add_argument("--address", help="Ray cluster address (default: start Ray locally)")
    rp.add_argument("--workers", type=_non_negative_int, help="local worker processes (0: every core)")
    rp.add_argument("--quiet", action="store_true", help="no progress bars")
    rp.set_defaults(func=cmd_reproduce)

    so = sub.add_parser("soak", help="refinement at bank capacity for a long stretch: memory and latency over time")
    so.add_argument("--checkpoint", required=True)
    so.add_argument("--episodes", type=_positive_int, default=200)
    so.add_argument("--capacity", type=_positive_int, help="bank capacity (default: the checkpoint's bank size)")
    so.add_argument("--seed", type=_non_negative_int, default=0)
    so.add_argument("--max-steps", type=_positive_int, default=RefineConfig.max_steps)
    so.add_argument("--out", required=True)
    so.add_argument("--quiet", action="store_true", help="no progress bar")
    so.set_defaults(func=cmd_soak)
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
