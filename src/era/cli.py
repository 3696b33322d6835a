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
    ABLATION_ROWS,
    ABLATION_SEED,
    DATASET_RULES,
    DATASET_SPAWNERS,
    DATASET_TEACHERS,
    DEFAULT_PPO_TIMESTEPS,
    DEMO_REFINE_EPISODES,
    DYNAMICS,
    FORK_BLOCKS,
    INDEX_KINDS,
    PERCEPTION_PRESETS,
    PROFILES,
    REFINE_LABELS,
    REFINE_MODES,
    REPRODUCE_PROFILES,
    BCConfig,
    BenchConfig,
    DatasetConfig,
    IndexConfig,
    PPOConfig,
    PretrainConfig,
    RefineConfig,
    RobustnessConfig,
    WorldConfig,
    refine_mode,
    to_dict,
)
from .errors import ConfigError, EraError, InputError
from .outputs import check_output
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


def _non_negative_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v >= 0 and v != float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return v


def _positive_int(text: str) -> int:
    v = _non_negative_int(text)
    if v == 0:
        raise argparse.ArgumentTypeError("expected an integer > 0, got 0")
    return v


# -- commands ------------------------------------------------------------------------------


def cmd_dataset(args: argparse.Namespace) -> int:
    from . import dataset

    check_output(args.out, "dataset", args.force)
    base = DatasetConfig.paper() if args.mode == "paper" else DatasetConfig()
    given = {"episodes": args.episodes, "seed": args.seed, "max_steps": args.max_steps, "spawner": args.spawner,
             "teacher": args.teacher, "episode_rule": args.episode_rule}
    cfg = replace(base, **{k: v for k, v in given.items() if v is not None})
    tic = time.perf_counter()
    ds = dataset.generate(cfg, workers=args.workers, progress=not args.quiet)
    if len(ds) == 0:
        raise InputError(f"no pair survived the {cfg.episode_rule!r} rule (no episode reached the goal?): "
                         "the data set would be empty, nothing written")
    dataset.save(ds, args.out)
    summary = ds.summary()
    per = "; ".join(f"{name}: {v['pairs']} pairs from {v['kept']}/{v['episodes']} episodes ({v['reached']} reached)"
                    for name, v in summary["spawners"].items())
    print(f"{cfg.teacher} data set ({cfg.spawner} spawner, rule {cfg.episode_rule}): {len(ds)} pairs "
          f"({summary['engaged_pairs']} with a non-empty event list) in {time.perf_counter() - tic:.1f} s "
          f"-> {args.out}\n  {per}")
    return 0


def _one_block(blocks: list[str]) -> str:
    if len(blocks) != 1 or blocks[0] not in PROFILES:
        raise InputError(f"--blocks: this command takes one block among {', '.join(PROFILES)}, got {','.join(blocks)!r}")
    return blocks[0]


def _bench_config(args: argparse.Namespace) -> BenchConfig:
    return BenchConfig(blocks=tuple(args.blocks), episodes=args.episodes, max_steps=args.max_steps,
                       seed=args.seed, workers=args.workers, failsafe=args.failsafe,
                       perception=getattr(args, "perception", BenchConfig.perception),
                       world=WorldConfig(dynamics=getattr(args, "dynamics", WorldConfig.dynamics)))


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
                   index: str | None = None) -> dict[str, dict]:
    """Controller options per method: ERA methods take the checkpoint (and a retrieval index
    override), BC and PPO their model."""
    opts: dict[str, dict] = {m: {"checkpoint": checkpoint, "backend": index}
                             for m in methods if m.startswith("era") and checkpoint}
    for m, path in (models or {}).items():
        opts.setdefault(m, {})["model"] = path
    return opts


def parse_checkpoints(text: str | None) -> dict[str, str] | None:
    """``--checkpoint``: one folder (None here), or ``LABEL=DIR,LABEL=DIR`` -> ``{LABEL: DIR}``."""
    if not text or "=" not in text:
        return None
    labelled = {}
    for item in _list(text):
        label, sep, path = item.partition("=")
        if not sep or not label.strip() or not path.strip():
            raise InputError(f"--checkpoint: expected DIR or LABEL=DIR pairs, got {item!r}")
        if label.strip() in labelled:
            raise InputError(f"--checkpoint: label {label.strip()!r} given twice")
        labelled[label.strip()] = path.strip()
    return labelled


def method_specs(methods: list[str], checkpoint: str | None, models: dict[str, str] | None = None,
                 index: str | None = None) -> list:
    """The benchmark's labelled methods. With ``--checkpoint LABEL=DIR,...`` every ERA method
    expands to one row per checkpoint (``era`` -> ``LABEL``, ``era-nocws`` -> ``era-nocws:LABEL``),
    all on the same seeded episodes, so they can be compared pairwise."""
    from .bench.protocol import MethodSpec

    labelled = parse_checkpoints(checkpoint)
    if labelled is None:
        opts = method_options(methods, checkpoint, models, index)
        return [MethodSpec(m, m, opts.get(m, {})) for m in methods]
    specs = []
    for m in methods:
        if m.startswith("era"):
            specs += [MethodSpec(label if m == "era" else f"{m}:{label}", m, {"checkpoint": path, "backend": index})
                      for label, path in labelled.items()]
        else:
            specs.append(MethodSpec(m, m, method_options([m], None, models, index).get(m, {})))
    return specs


def paired_lines(result, baseline: str, cfg: BenchConfig) -> str:
    """``--paired B``: every other method against B on the same episodes: success (>), collision per
    engaged step (<) and collision steps per flight (<)."""
    from .bench.metrics import compare_methods

    labels = list(dict.fromkeys(r["method"] for r in result.rows))
    lines = [f"paired with {baseline} (bootstrap of the per-episode difference, 95 %):"]
    for b in dict.fromkeys(r["block"] for r in result.rows):
        for m in labels:
            if m == baseline:
                continue
            for metric, claim in (("success_rate", ">"), ("collision_rate", "<"), ("collision_steps_per_flight", "<")):
                c = compare_methods(result.episodes, b, m, baseline, metric, claim, cfg)
                lines.append(f"  {b}: {c.describe(m, baseline, metric)}")
    return "\n".join(lines) + "\n"


def run_bench(methods: list[str], cfg: BenchConfig, out: Path, scenario_path: str | None = None,
              quiet: bool = False, checkpoint: str | None = None, models: dict[str, str] | None = None,
              index: str | None = None, jitter: float = 0.0, record: bool = False, paired: str | None = None) -> str:
    """Run the benchmark, write results under ``out`` and return the printed table (``record``:
    every episode's flight recording too, under ``out/recordings``; ``paired``: a method every
    other is compared with, episode by episode)."""
    from .bench.protocol import run_methods
    from .bench.report import format_table, write_results
    from .parallel import current_backend
    from .world.scenario import load_scenario

    if jitter and not scenario_path:
        raise InputError("--jitter: only applies to a --scenario")
    if not methods:
        raise InputError("--methods: expected at least one method name")
    scenario = load_scenario(scenario_path, cfg.world) if scenario_path else None
    cfg = replace(cfg, scenario_jitter=jitter)
    tic = time.perf_counter()
    record_dir = out / "recordings" if record else None
    specs = method_specs(methods, checkpoint, models, index)
    if paired is not None and paired not in [s.label for s in specs]:
        raise InputError(f"--paired: {paired!r} is not one of the methods ({', '.join(s.label for s in specs)})")
    result = run_methods(specs, cfg, scenario=scenario, progress=not quiet, record_dir=record_dir)
    meta = {"era_version": __version__, "methods": methods, "config": to_dict(cfg),
            "scenario": scenario_path, "checkpoint": checkpoint, "models": models, "index": index,
            "executor": current_backend(), "wall_s": round(time.perf_counter() - tic, 2)}
    write_results(result, out, meta)
    table = format_table(result.rows)
    if paired is not None:
        table += paired_lines(result, paired, cfg)
    if scenario is not None:
        clear = "\n".join(f"  {r['method']}: min clearance per episode "
                          + ", ".join("-" if c is None else f"{c:.3f}" for c in r["min_clearance"])
                          for r in result.rows)
        table += clear + "\n"
    if record_dir is not None:
        from .recording import describe_recordings

        table += describe_recordings(record_dir) + "\n"
    return table


def cmd_bench(args: argparse.Namespace) -> int:
    from .parallel import use_backend

    out = check_output(args.out, "bench", args.force)
    with use_backend(args.executor, args.address):
        table = run_bench(args.methods, _bench_config(args), out, args.scenario, args.quiet, args.checkpoint,
                          parse_models(args.models), args.index, jitter=args.jitter, record=args.record,
                          paired=args.paired)
    print(table)
    print(f"results -> {args.out}/results.json, results.csv, results.png")
    return 0


def cmd_pretrain(args: argparse.Namespace) -> int:
    from . import checkpoint, dataset
    from .pretrain import build_checkpoint, write_loss_curves, write_report

    check_output(args.out, "pretrain", args.force)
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
    from .world.scenario import load_scenario

    check_output(args.out, "explain", args.force)
    block = _one_block(args.blocks)
    scenario = load_scenario(args.scenario) if args.scenario else None
    ctrl = make_controller(args.method, checkpoint=args.checkpoint)
    cfg = BenchConfig(seed=args.seed, max_steps=args.max_steps)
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
    from .recording import Recording, record_methods
    from .replay import write_replay

    out = check_output(args.out, "replay", args.force)
    if args.recordings:
        if args.checkpoint or args.scenario:
            raise InputError("recordings: give recordings, or --checkpoint with --scenario / --blocks, not both")
        recordings = [Recording.load(p) for p in args.recordings]
        source = {"recordings": [str(p) for p in args.recordings]}
    else:
        if not args.checkpoint and any(m.startswith("era") for m in args.methods):
            raise InputError("--checkpoint: needed to run ERA (or pass RECORDING files)")
        from .world.scenario import load_scenario

        scenario = load_scenario(args.scenario) if args.scenario else None
        block = None if scenario else _one_block(args.blocks)
        cfg = BenchConfig(seed=args.seed, max_steps=args.max_steps)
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


def cmd_train_bc(args: argparse.Namespace) -> int:
    from . import dataset
    from .train.bc import save_bc, train_bc

    check_output(args.out, "train-bc", args.force)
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

    check_output(args.out, "train-ppo", args.force)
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

    check_output(args.out, "refine")
    levers = {} if args.label is None else {"label": args.label}
    cfg = refine_mode(args.mode, episodes=args.episodes, save_every=args.save_every, seed=args.seed,
                      max_steps=args.max_steps, use_rphys=not args.no_rphys, capacity=args.capacity,
                      replacement=args.replacement, recalibrate_every=args.recalibrate_every, **levers)
    tic = time.perf_counter()
    episodes = refine(args.checkpoint, cfg, args.out, progress=not args.quiet)
    print(f"refined {len(episodes)} episodes ({cfg.mode} mode) in {time.perf_counter() - tic:.1f} s -> {args.out}")
    for e in episodes:
        if e["episode"] % cfg.save_every == cfg.save_every - 1 or e["episode"] == len(episodes) - 1:
            print(f"  after episode {e['episode'] + 1:>4}: bank {e['bank_size']}, difficulty {e['difficulty']:.2f} "
                  f"({e['profile']}), last success {e['success_rate'] or 0:.3f}")
    print(f"checkpoints {args.out}/ep000 ... ; log {args.out}/transitions.sqlite; "
          f"{args.out}/training.csv, training_dynamics.png")
    return 0


def cmd_ablate(args: argparse.Namespace) -> int:
    from .ablation import ablate
    from .config import AblationConfig

    check_output(args.out, "ablate")
    cfg = AblationConfig(
        rows=tuple(args.rows) if args.rows else AblationConfig.rows,
        refine=RefineConfig(episodes=args.episodes, save_every=args.episodes or 1, seed=args.refine_seed,
                            max_steps=args.max_steps),
        dataset=DatasetConfig(episodes=args.data_episodes),
        given_data=None if args.given_data == "none" else args.given_data,
        bench=BenchConfig(episodes=args.bench_episodes, seed=args.seed, workers=args.workers,
                          blocks=tuple(args.blocks)))
    tic = time.perf_counter()
    result = ablate(args.checkpoint, cfg, args.out, progress=not args.quiet)
    print((result.out / "ablation.md").read_text())
    print(f"ablation of {len(cfg.rows)} rows in {time.perf_counter() - tic:.0f} s -> {args.out}/ablation.md, "
          "results.json, comparisons.json")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from .checkpoint import load
    from .validate import validate, write_validation

    check_output(args.out, "validate", args.force)
    block = _one_block(args.blocks)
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
    from .checkpoint import load
    from .fidelity import format_fidelity, measure_fidelity, write_fidelity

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


def cmd_latency(args: argparse.Namespace) -> int:
    from .bench.latency import format_latency, measure_latency, write_latency
    from .checkpoint import load

    check_output(args.out, "latency", args.force)
    ckpt = load(args.checkpoint, backend=args.index)
    report = measure_latency(ckpt, tuple(args.batch), args.threads, batch_threads=args.batch_threads,
                             progress=not args.quiet)
    report["checkpoint"] = args.checkpoint
    write_latency(report, args.out)
    print(format_latency(report))
    print(f"-> {args.out}/latency.json")
    return 0


def cmd_scale(args: argparse.Namespace) -> int:
    from .bench.scale import format_scale, measure_scale, write_scale
    from .checkpoint import load

    check_output(args.out, "scale", args.force)
    bad = [k for k in args.index if k not in INDEX_KINDS or k == "auto"]
    if bad:
        raise InputError(f"--index: unknown {', '.join(map(repr, bad))}; expected some of "
                         f"{', '.join(k for k in INDEX_KINDS if k != 'auto')}")
    ckpt = Path(args.checkpoint)
    siblings = sorted((p for p in ckpt.parent.glob("ep[0-9][0-9][0-9]*") if (p / "manifest.json").is_file()),
                      key=lambda p: int(p.name[2:]))
    paths = siblings if ckpt in siblings else [ckpt]
    banks = [(p.name, load(p).bank) for p in paths]
    index = IndexConfig(threads=1, hnsw_ef_search=args.hnsw_ef_search, ivf_nlist=args.ivf_nlist,
                        ivf_nprobe=args.ivf_nprobe, ivf_train_per_list=args.ivf_train_per_list, pq_m=args.pq_m,
                        rerank_factor=args.rerank_factor)
    rows = measure_scale(banks, tuple(args.sizes), tuple(args.index), index, progress=not args.quiet)
    write_scale(rows, paths, args.out)
    print(format_scale(rows))
    print(f"-> {args.out}/scale.json, scale.png")
    return 0


def cmd_bench_world(args: argparse.Namespace) -> int:
    from .bench.world_speed import measure

    print(f"world throughput, {args.intruders} active intruders, {args.steps} steps (single process), "
          f"{args.dynamics} dynamics, {args.perception} perception:")
    for b in args.batch:
        r = measure(b, args.intruders, args.steps, dynamics=args.dynamics, perception=args.perception)
        print(f"  B={b:>5}: {r.world_steps_per_s:>12,.0f} env-steps/s (world + spawner)   "
              f"{r.with_events_steps_per_s:>12,.0f} env-steps/s (with event extraction)")
    return 0


def cmd_robustness(args: argparse.Namespace) -> int:
    from .robustness import default_methods, format_markdown, run_robustness, write_robustness

    out = check_output(args.out, "robustness", args.force)
    cfg = RobustnessConfig(blocks=tuple(args.blocks), conditions=tuple(args.conditions), episodes=args.episodes,
                           max_steps=args.max_steps, seed=args.seed, workers=args.workers)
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


def cmd_demo(args: argparse.Namespace) -> int:
    from . import checkpoint, dataset
    from .io import write_text
    from .pretrain import build_checkpoint, write_loss_curves, write_report
    from .refine import refine

    out = check_output(args.out, "demo", args.force)
    tic = time.perf_counter()
    stages = 4 if args.refine_episodes else 3
    print(f"ERA demo -> {out}\n[1/{stages}] expert data set ({args.dataset_episodes} VPF episodes)")
    ds = dataset.generate(DatasetConfig(episodes=args.dataset_episodes), workers=args.workers, progress=not args.quiet)
    dataset.save(ds, out / "expert.npz")
    print(f"      {len(ds)} pairs ({int((ds.counts > 0).sum())} engaged) from {int(ds.episode_kept.sum())} "
          f"episodes kept of {len(ds.episode_kept)} ({int(ds.episode_reached.sum())} reached the goal)")
    print(f"[2/{stages}] pretraining ({args.epochs} epochs), bank and latent dynamics")
    ckpt, result = build_checkpoint(ds, PretrainConfig(epochs=args.epochs), progress=not args.quiet)
    ckpt_dir = out / "era0"
    checkpoint.save(ckpt, ckpt_dir)
    write_loss_curves(result.history, ckpt_dir)
    write_report(result.report, ckpt_dir)
    r, f = result.report, result.report["final"]
    print(f"      held-out losses: metric {f['heldout_metric']:.4f}, imitation {f['heldout_imitation']:.4f}; "
          f"Pearson(latent distance, D_phys) {r['heldout_latent_dphys_pearson']:.3f}; bank {r['bank_size']}")
    checkpoints = {"ERA-0": str(ckpt_dir)}
    refined = ""
    if args.refine_episodes:
        n = args.refine_episodes
        rcfg = refine_mode("improved", episodes=n, save_every=n)
        print(f"[3/{stages}] online refinement, improved mode ({n} curriculum episodes; hindsight labels from the "
              "sensing-limited oracle, progress-aware growth, reliability gate)")
        eps = refine(str(ckpt_dir), rcfg, out / "refine", progress=not args.quiet)
        checkpoints[f"ERA-{n}"] = str(out / "refine" / f"ep{n:03d}")
        refined = (f"Online refinement (improved mode, {n} episodes): bank {r['bank_size']} -> "
                   f"{eps[-1]['bank_size']} entries; checkpoint refine/ep{n:03d}/, curves refine/training_dynamics.png."
                   "\n\n")
        print(f"      bank {r['bank_size']} -> {eps[-1]['bank_size']} entries -> {checkpoints[f'ERA-{n}']}")
    cfg = BenchConfig(episodes=args.episodes, workers=args.workers)
    names = " and ".join(checkpoints)
    print(f"[{stages}/{stages}] benchmark: {names} vs VPF on {', '.join(cfg.blocks)} ({cfg.episodes} episodes each, "
          f"{cfg.max_steps}-step limit, the same episodes for every method)")
    table = run_bench(["era", "vpf"], cfg, out, quiet=args.quiet,
                      checkpoint=",".join(f"{k}={v}" for k, v in checkpoints.items()), paired="vpf")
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
        f"## Benchmark (DESIGN §6): {names} against the VPF teacher\n\n```\n" + table + "```\n\n"
        "![rates](results.png)\n\n"
        f"Wall time: {wall:.0f} s. Rows: results.json / results.csv; checkpoints: "
        + ", ".join(f"{k}: {Path(v).relative_to(out)}/" for k, v in checkpoints.items()) + ".\n"))
    print(f"report -> {out}/report.md ({wall:.0f} s)")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .config import reproduce_profile
    from .reproduce.pipeline import reproduce

    cfg = reproduce_profile(args.profile)
    if args.workers is not None:
        cfg = replace(cfg, bench=replace(cfg.bench, workers=args.workers))
    only = tuple(args.only) if args.only else None
    check_output(args.out, "reproduce")
    result = reproduce(cfg, args.out, backend=args.executor, address=args.address, only=only, progress=not args.quiet)
    print(f"ran {len(result.ran)} stage(s) ({', '.join(result.ran) or 'none'}), "
          f"skipped {len(result.skipped)} already done; {result.wall_s:.0f} s")
    if result.report is not None:
        print(f"report -> {result.report} and {result.report.with_suffix('.html')}")
    return 0


def cmd_soak(args: argparse.Namespace) -> int:
    from .soak import format_soak, soak

    check_output(args.out, "soak", args.force)
    episodes = args.episodes if (args.episodes is not None or args.minutes is not None) else 200
    result = soak(args.checkpoint, episodes, args.out, capacity=args.capacity, seed=args.seed,
                  max_steps=args.max_steps, progress=not args.quiet, index=args.index, minutes=args.minutes)
    print(format_soak(result))
    print(f"-> {args.out}/soak.json, soak.png")
    return 0


class _HelpFormatter(argparse.HelpFormatter):
    """Every flag's help line ends with its default (when it has one worth saying)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if "%(default)" in text or not action.option_strings or d is None or d is False or d is argparse.SUPPRESS:
            return text
        shown = ",".join(map(str, d)) if isinstance(d, (list, tuple)) else d
        return f"{text} (default: {str(shown).replace('%', '%%')})"


def _command(sub, name: str, help: str, func) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help, description=help, formatter_class=_HelpFormatter)
    p.set_defaults(func=func)
    return p


def _out(p: argparse.ArgumentParser, what: str, required: bool = True, default: str | None = None,
         force: bool = True) -> None:
    p.add_argument("--out", required=required, default=default, help=what)
    if force:
        p.add_argument("--force", action="store_true",
                       help="replace this command's own earlier output at --out (never anything else)")


def _quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _workers(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=_non_negative_int, default=0, help="local worker processes (0: every core)")


def _executor(p: argparse.ArgumentParser) -> None:
    p.add_argument("--executor", default="local", choices=["local", "ray"],
                   help="where episodes and training runs execute: local processes or Ray tasks")
    p.add_argument("--address", help="Ray cluster address for --executor ray (default: start Ray on this machine)")


def _index(p: argparse.ArgumentParser, default: str | None, what: str) -> None:
    p.add_argument("--index", default=default, choices=list(INDEX_KINDS), help=what)


def _blocks(p: argparse.ArgumentParser, single: bool, default: list[str]) -> None:
    p.add_argument("--blocks", type=_list, default=default,
                   help=("one block" if single else "comma-separated blocks")
                   + f" among {', '.join(PROFILES if single else (*PROFILES, *FORK_BLOCKS))}")


def _ints(text: str) -> list[int]:
    return [_positive_int(x) for x in _list(text)]


def build_parser() -> argparse.ArgumentParser:
    from .controllers import CONTROLLERS

    methods = ", ".join(CONTROLLERS)
    p = _Parser(prog="era", description="ERA: Event-Retrieve-Action for interpretable UAV avoidance.",
                formatter_class=_HelpFormatter)
    p.add_argument("--version", action="version", version=f"era {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")

    d = _command(sub, "dataset", "fly the teacher and write the demonstration data set ERA-0's bank is built from",
                 cmd_dataset)
    d.add_argument("--mode", choices=["default", "paper"], default="default",
                   help="default: the covering set (VPF under the expert spawner in 1/5 of the episodes and the "
                        "curriculum's medium and extreme profiles in the rest, 2000-step limit, every step of every "
                        "episode kept); paper: the paper's gentle expert set (50 episodes, 1000 "
                        "steps, expert spawner, VPF, goal-reaching episodes), bit for bit as before")
    d.add_argument("--episodes", type=_positive_int, default=None,
                   help=f"teacher episodes to fly (default: {DatasetConfig.episodes}; paper: 50)")
    d.add_argument("--seed", type=_non_negative_int, default=DatasetConfig.seed, help="seed of the episodes")
    d.add_argument("--max-steps", type=_positive_int, default=None,
                   help=f"step limit per episode (default: {DatasetConfig.max_steps}; paper: 1000)")
    d.add_argument("--spawner", choices=list(DATASET_SPAWNERS), default=None,
                   help=f"expert, curriculum (alternating medium / extreme) or mix (default: {DatasetConfig.spawner}; "
                        "paper: expert)")
    d.add_argument("--teacher", choices=list(DATASET_TEACHERS), default=None,
                   help="vpf, or oracle (era's planner, seeing only what the 5 m event trigger admits; much slower) "
                        f"(default: {DatasetConfig.teacher})")
    d.add_argument("--rule", dest="episode_rule", choices=list(DATASET_RULES), default=None,
                   help="pairs kept: reached-only (goal-reaching episodes), all (every step), or trim (every step less the "
                        f"H = 5 decisions up to each collision) (default: {DatasetConfig.episode_rule}; paper: "
                        "reached-only)")
    _workers(d)
    _out(d, "output file (.npz)")
    _quiet(d)

    b = _command(sub, "bench", "run the benchmark protocol and write results.json / .csv / .png", cmd_bench)
    b.add_argument("--methods", type=_list, default=["vpf"], help=f"comma-separated methods among {methods}")
    b.add_argument("--checkpoint", help="ERA checkpoint folder (for the era methods), or LABEL=DIR,LABEL=DIR to fly "
                                        "several checkpoints on the same episodes (one row each, named by LABEL)")
    b.add_argument("--paired", metavar="METHOD",
                   help="also compare every other method with this one, episode by episode (success, collision and "
                        "collision steps per flight: differences with 95 %% intervals and a holds / does not hold / "
                        "inconclusive verdict)")
    b.add_argument("--models", help="baseline models, e.g. bc=DIR,ppo=DIR")
    _index(b, None, "retrieval index for ERA methods (default: the checkpoint's own)")
    _blocks(b, False, list(BenchConfig.blocks))
    b.add_argument("--episodes", type=_positive_int, default=BenchConfig.episodes, help="episodes per block")
    b.add_argument("--max-steps", type=_positive_int, default=BenchConfig.max_steps, help="step limit per episode")
    b.add_argument("--seed", type=_non_negative_int, default=BenchConfig.seed, help="protocol seed (goals, intruders)")
    b.add_argument("--failsafe", action="store_true",
                   help="fly every method inside era.controllers.Failsafe (bad, stale or failing decisions become "
                        "safe commands, counted in failsafe_rate)")
    _workers(b)
    _executor(b)
    b.add_argument("--perception", default=BenchConfig.perception, choices=list(PERCEPTION_PRESETS),
                   help="what the controllers see: clean, noisy or degraded detections (era.perception); "
                        "collisions are judged on the true state")
    b.add_argument("--dynamics", default=WorldConfig.dynamics, choices=list(DYNAMICS),
                   help="the ego's motion model: point (velocity tracking under a_max) or quadrotor "
                        "(era.world.quadrotor: PX4-like velocity loop, tilt and thrust limits, attitude lag, drag)")
    b.add_argument("--scenario", help="run a user-written encounter (JSON) instead of the blocks")
    b.add_argument("--record", action="store_true",
                   help="also write every episode's flight (OUT/recordings/*.npz; `era replay` draws them)")
    b.add_argument("--jitter", type=_non_negative_float, default=0.0,
                   help="with --scenario: perturb its intruders' positions (m) and velocities (m/s) by a seeded "
                        "Gaussian of this standard deviation per episode (0: the scenario runs once)")
    _out(b, "output folder")
    _quiet(b)

    t = _command(sub, "pretrain", "pretrain the encoder, build the bank, fit the latent dynamics", cmd_pretrain)
    t.add_argument("--data", required=True, help="expert data set from `era dataset`")
    _out(t, "checkpoint folder")
    t.add_argument("--epochs", type=_positive_int, default=PretrainConfig.epochs, help="training epochs")
    t.add_argument("--seed", type=_non_negative_int, default=PretrainConfig.seed, help="training seed")
    t.add_argument("--fraction", type=float, default=1.0, help="share of the expert episodes to use, in (0, 1]")
    _quiet(t)

    x = _command(sub, "explain", "print and draw the traces of chosen steps of an ERA episode", cmd_explain)
    x.add_argument("--checkpoint", required=True, help="ERA checkpoint folder")
    _out(x, "output folder (explain.json, explain.png)")
    x.add_argument("--method", default="era", help="an ERA method: era, era-nocws, era-nofilter")
    _blocks(x, True, ["medium"])
    x.add_argument("--episode", type=_non_negative_int, default=0, help="benchmark episode index in the block")
    x.add_argument("--seed", type=_non_negative_int, default=BenchConfig.seed, help="protocol seed")
    x.add_argument("--max-steps", type=_positive_int, default=BenchConfig.max_steps, help="step limit")
    x.add_argument("--steps", type=lambda t: [_non_negative_int(v) for v in _list(t)], default=None,
                   help="comma-separated steps to explain (default: informative ones)")
    x.add_argument("--n-steps", type=_positive_int, default=3, help="how many steps to pick when --steps is not given")
    x.add_argument("--scenario", help="explain a user-written encounter (JSON) instead of a block's episode")

    y = _command(sub, "replay", "a self-contained 3-D replay page (replay.html) of recorded or freshly run flights",
                 cmd_replay)
    y.add_argument("recordings", nargs="*", metavar="RECORDING",
                   help="recordings (.npz from `era bench --record` / `era explain`) to show together")
    y.add_argument("--checkpoint", help="instead of recordings: run the episode with this ERA checkpoint")
    y.add_argument("--methods", type=_list, default=["era", "vpf"],
                   help=f"with --checkpoint: comma-separated methods on the same seed, among {methods}")
    _blocks(y, True, ["medium"])
    y.add_argument("--episode", type=_non_negative_int, default=0, help="benchmark episode index in the block")
    y.add_argument("--scenario", help="with --checkpoint: a user-written encounter (JSON) instead of the block")
    y.add_argument("--seed", type=_non_negative_int, default=BenchConfig.seed, help="protocol seed")
    y.add_argument("--max-steps", type=_positive_int, default=BenchConfig.max_steps, help="step limit")
    _out(y, "output folder (replay.html, replay.json; recordings/ for episodes run here)")

    c = _command(sub, "train-bc", "train the behavioural-cloning baseline on the expert data", cmd_train_bc)
    c.add_argument("--data", required=True, help="expert data set from `era dataset`")
    _out(c, "model folder")
    c.add_argument("--fraction", type=float, default=BCConfig.fraction, help="share of the expert episodes, in (0, 1]")
    c.add_argument("--epochs", type=_positive_int, default=BCConfig.epochs, help="training epochs")
    c.add_argument("--seed", type=_non_negative_int, default=BCConfig.seed, help="training seed")
    _quiet(c)

    o = _command(sub, "train-ppo", "train the PPO baseline (stable-baselines3) under the curriculum", cmd_train_ppo)
    o.add_argument("--timesteps", type=_positive_int, default=DEFAULT_PPO_TIMESTEPS,
                   help="training budget in environment steps (the default takes about an hour on 2 cores)")
    o.add_argument("--envs", type=_positive_int, default=PPOConfig.n_envs, help="vectorised environments")
    o.add_argument("--seed", type=_non_negative_int, default=PPOConfig.seed, help="training seed")
    _out(o, "model folder")
    _quiet(o)

    r = _command(sub, "refine", "online refinement under the adversarial curriculum (re-running resumes)", cmd_refine)
    r.add_argument("--checkpoint", required=True, help="the checkpoint to start from (e.g. from `era pretrain`)")
    r.add_argument("--episodes", type=_non_negative_int, default=RefineConfig.episodes, help="refinement episodes")
    r.add_argument("--save-every", type=_positive_int, default=RefineConfig.save_every,
                   help="write a checkpoint RUN/epNNN every this many episodes")
    r.add_argument("--seed", type=_non_negative_int, default=RefineConfig.seed, help="curriculum seed")
    r.add_argument("--max-steps", type=_positive_int, default=RefineConfig.max_steps, help="step limit per episode")
    r.add_argument("--no-rphys", action="store_true", help="never update Psi (the paper's w/o R_phys ablation)")
    r.add_argument("--capacity", type=_positive_int, default=RefineConfig.capacity,
                   help="bank capacity; a full bank replaces an entry by --replacement (default: unbounded)")
    r.add_argument("--replacement", choices=["least-reliable", "fifo", "nearest"], default=RefineConfig.replacement,
                   help="which entry a full bank gives up")
    r.add_argument("--mode", choices=list(REFINE_MODES), default="improved",
                   help="paper: the paper's algorithm (ERA's own safe actions grow the bank); improved: hindsight "
                        "labels from the sensing-limited oracle, progress-aware growth, stalls and a reliability gate")
    r.add_argument("--recalibrate-every", type=_non_negative_int, default=RefineConfig.recalibrate_every,
                   help="recompute the coverage calibration of the growing bank every this many episodes (0: never); "
                        "to resume a run written before this option, give its --save-every")
    r.add_argument("--label", choices=list(REFINE_LABELS), default=None,
                   help="override the mode's label of grown entries (self, teacher: VPF, hindsight: oracle)")
    _out(r, "run folder (re-running the same command resumes it)", force=False)
    _quiet(r)

    ab = _command(sub, "ablate", "every refinement lever alone and together, on the powered protocol (re-running "
                  "resumes)", cmd_ablate)
    ab.add_argument("--checkpoint", required=True,
                    help="the given ERA-0 the lever rows start from (e.g. the demo's era0); data rows pretrain as it was")
    ab.add_argument("--episodes", type=_positive_int, default=100, help="refinement episodes per row")
    ab.add_argument("--bench-episodes", type=_positive_int, default=100, help="benchmark episodes per block")
    ab.add_argument("--seed", type=_non_negative_int, default=ABLATION_SEED,
                    help="benchmark protocol seed (one no training stage uses)")
    ab.add_argument("--refine-seed", type=_non_negative_int, default=RefineConfig.seed, help="curriculum seed")
    ab.add_argument("--max-steps", type=_positive_int, default=RefineConfig.max_steps,
                    help="step limit per refinement episode")
    ab.add_argument("--data-episodes", type=_positive_int, default=DatasetConfig.episodes,
                    help="episodes of each covering data set")
    ab.add_argument("--given-data", choices=("vpf", "paper", "oracle", "none"), default="vpf",
                    help="the data the given checkpoint was built from (default: the covering VPF set, as era demo "
                         "and era pretrain build it); that data row starts from the given checkpoint itself")
    ab.add_argument("--rows", type=_list, help=f"comma-separated rows among {', '.join(ABLATION_ROWS)} (default: all)")
    _blocks(ab, False, list(BenchConfig.blocks))
    _workers(ab)
    _out(ab, "output folder; re-running the same command resumes it", force=False)
    _quiet(ab)

    v = _command(sub, "validate", "latent transition fidelity and contraction on a held-out episode", cmd_validate)
    v.add_argument("--checkpoint", required=True, help="ERA checkpoint folder")
    _out(v, "output folder (validate.json, validate.png)")
    _blocks(v, True, ["extreme"])
    v.add_argument("--seed", type=_non_negative_int, default=12345, help="protocol seed of the held-out episode")
    v.add_argument("--max-steps", type=_positive_int, default=BenchConfig.max_steps, help="step limit")

    fi = _command(sub, "fidelity", "ERA's retrieved residual against its teacher's on held-out teacher flights",
                  cmd_fidelity)
    fi.add_argument("--checkpoint", required=True, help="ERA checkpoint folder")
    _out(fi, "output folder (fidelity.json, fidelity.txt, fidelity.png)")
    _blocks(fi, False, list(BenchConfig.blocks))
    fi.add_argument("--episodes", type=_positive_int, default=5, help="held-out teacher episodes per block")
    fi.add_argument("--seed", type=_non_negative_int, default=0,
                    help="seed of the held-out episodes (named fidelity/BLOCK: no data set or benchmark uses them)")
    fi.add_argument("--max-steps", type=_positive_int, default=BenchConfig.max_steps, help="step limit per episode")
    fi.add_argument("--teacher", choices=list(DATASET_TEACHERS), default="vpf", help="the teacher to compare with")
    _workers(fi)
    _quiet(fi)

    la = _command(sub, "latency", "per-stage decision latency (Table IV) and static footprint", cmd_latency)
    la.add_argument("--checkpoint", required=True, help="ERA checkpoint folder")
    _out(la, "output folder (latency.json, latency.txt)")
    _index(la, None, "retrieval index to deploy with (default: the checkpoint's own; auto measures which is fastest)")
    la.add_argument("--batch", type=_ints, default=[1, 256], help="comma-separated batch sizes")
    la.add_argument("--threads", type=_positive_int, default=1, help="threads for single decisions")
    la.add_argument("--batch-threads", type=_positive_int, default=os.cpu_count() or 1,
                    help="threads for batched decisions (default: every core)")
    _quiet(la)

    sc = _command(sub, "scale", "bank size vs memory, retrieval latency and recall (Table V, Fig. 9)", cmd_scale)
    sc.add_argument("--checkpoint", required=True, help="a checkpoint; its sibling ep* checkpoints are included")
    _out(sc, "output folder (scale.json, scale.png)")
    sc.add_argument("--sizes", type=_ints, default=[100_000, 300_000, 1_000_000],
                    help="synthetic bank sizes grown from the last checkpoint's bank")
    sc.add_argument("--index", type=_list, default=["exact", "hnsw", "ivf"],
                    help=f"comma-separated retrieval indexes among {', '.join(k for k in INDEX_KINDS if k != 'auto')}")
    for flag, what in (("--hnsw-ef-search", "HNSW efSearch"), ("--ivf-nlist", "IVF inverted lists (capped at size/39)"),
                       ("--ivf-nprobe", "IVF lists probed"), ("--ivf-train-per-list", "IVF k-means samples per list"),
                       ("--pq-m", "IVF-PQ sub-quantizers"),
                       ("--rerank-factor", "ivf-pq / hnsw-sq8: candidates re-ranked exactly, × k")):
        name = flag[2:].replace("-", "_")
        sc.add_argument(flag, type=_positive_int, default=getattr(IndexConfig, name), help=f"{what}")
    _quiet(sc)

    w = _command(sub, "bench-world", "print the simulator's throughput in env-steps/s", cmd_bench_world)
    w.add_argument("--batch", type=_ints, default=[1, 256], help="comma-separated batch sizes")
    w.add_argument("--intruders", type=_non_negative_int, default=22, help="active intruders per environment")
    w.add_argument("--steps", type=_positive_int, default=400, help="steps per measurement")
    w.add_argument("--dynamics", default=WorldConfig.dynamics, choices=list(DYNAMICS), help="the ego's motion model")
    w.add_argument("--perception", default=BenchConfig.perception, choices=list(PERCEPTION_PRESETS),
                   help="perception preset the events go through")

    rb = _command(sub, "robustness", "every method on the fork blocks under imperfect perception and quadrotor "
                  "dynamics: the robustness table and its bar chart", cmd_robustness)
    rb.add_argument("--checkpoint", help="ERA checkpoint folder (adds era and era-nocws, and the CWS diagnosis)")
    rb.add_argument("--models", help="baseline models, e.g. bc=DIR,ppo=DIR")
    rb.add_argument("--methods", type=_list, help="keep only these of the available methods (default: all)")
    rb.add_argument("--blocks", type=_list, default=list(RobustnessConfig.blocks),
                    help=f"comma-separated blocks among {', '.join((*PROFILES, *FORK_BLOCKS))}")
    rb.add_argument("--conditions", type=_list, default=list(RobustnessConfig.conditions),
                    help="comma-separated PERCEPTION/DYNAMICS pairs; the first is the reference")
    rb.add_argument("--episodes", type=_positive_int, default=RobustnessConfig.episodes,
                    help="episodes per block and condition")
    rb.add_argument("--max-steps", type=_positive_int, default=RobustnessConfig.max_steps, help="step limit per episode")
    rb.add_argument("--seed", type=_non_negative_int, default=RobustnessConfig.seed, help="protocol seed")
    _workers(rb)
    _out(rb, "output folder")
    _quiet(rb)

    m = _command(sub, "demo", "the main job on embedded defaults (report under runs/demo)", cmd_demo)
    _out(m, "output folder", required=False, default="runs/demo")
    m.add_argument("--episodes", type=_positive_int, default=BenchConfig.episodes, help="benchmark episodes per block")
    m.add_argument("--dataset-episodes", type=_positive_int, default=DatasetConfig.episodes, help="teacher episodes")
    m.add_argument("--epochs", type=_positive_int, default=PretrainConfig.epochs, help="pretraining epochs")
    m.add_argument("--refine-episodes", type=_non_negative_int, default=DEMO_REFINE_EPISODES,
                   help="episodes of online refinement (improved mode) after pretraining; the benchmark then flies "
                        "ERA-0 and the refined checkpoint (0: no refinement)")
    _workers(m)
    _quiet(m)

    rp = _command(sub, "reproduce", "every table and figure of the paper, side by side with it (report.md/.html)",
                  cmd_reproduce)
    rp.add_argument("--profile", default="quick", choices=list(REPRODUCE_PROFILES),
                    help="quick (about 20 min here), full (the paper's protocol, about an hour) or tiny (the tests' size)")
    _out(rp, "output folder; re-running the same command resumes it", required=False, default="runs/reproduce",
         force=False)
    rp.add_argument("--only", type=_list, help=f"comma-separated experiments among {', '.join(EXPERIMENTS)}")
    _executor(rp)
    rp.add_argument("--workers", type=_non_negative_int, help="local worker processes (0: every core)")
    _quiet(rp)

    so = _command(sub, "soak", "refinement at bank capacity for a long stretch: memory and latency over time", cmd_soak)
    so.add_argument("--checkpoint", required=True, help="ERA checkpoint folder")
    so.add_argument("--episodes", type=_positive_int, default=None,
                    help="refinement episodes (with --minutes: at most this many; default 200 without --minutes)")
    so.add_argument("--minutes", type=float, default=None, help="run episodes until this much wall time has passed")
    _index(so, None, "retrieval index (default: the checkpoint's own); hnsw exercises the index's in-place replacement")
    so.add_argument("--capacity", type=_positive_int, help="bank capacity (default: the checkpoint's bank size)")
    so.add_argument("--seed", type=_non_negative_int, default=0, help="curriculum seed")
    so.add_argument("--max-steps", type=_positive_int, default=RefineConfig.max_steps, help="step limit per episode")
    _out(so, "output folder (soak.json, soak.png, the transition log)")
    _quiet(so)
    return p


def _flag_names(parser: argparse.ArgumentParser, command: str) -> dict[str, str]:
    """Config field / destination name -> the flag a user typed, for the chosen subcommand."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:
            sub = action.choices[command]
            return {a.dest: a.option_strings[-1] for a in sub._actions if a.option_strings}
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
