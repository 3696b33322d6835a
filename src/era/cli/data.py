"""``era dataset``, ``pretrain``, ``train-bc``, ``train-ppo`` and ``refine``: the training stages."""

from __future__ import annotations

import argparse
import time

from era.artifacts.outputs import check_output
from era.cli import common
from era.cli.flags import Flag, add_flags, config_from_args, param_default
from era.errors import InputError
from era.forecast.config import FORECASTS
from era.retrieval.config import PretrainConfig
from era.train.build import build_and_save
from era.train.config import DATASET_RULES, DATASET_SPAWNERS, DATASET_TEACHERS, BCConfig, DatasetConfig, PPOConfig
from era.train.refine.config import REFINE_LABELS, REFINE_MODES, REPLACEMENT_RULES, RefineConfig, refine_mode

_D, _P = DatasetConfig(), DatasetConfig.paper()
_BY_MODE = {name: f"default: {getattr(_D, name)}; paper: {getattr(_P, name)}"
            for name in ("episodes", "max_steps", "spawner", "teacher", "episode_rule")}
_DATASET = {
    "episodes": Flag(positive=True, unset=True, note=_BY_MODE["episodes"]),
    "seed": Flag(),
    "max_steps": Flag(positive=True, unset=True, note=_BY_MODE["max_steps"]),
    "spawner": Flag(choices=DATASET_SPAWNERS, unset=True, note=_BY_MODE["spawner"]),
    "teacher": Flag(choices=DATASET_TEACHERS, unset=True, note=_BY_MODE["teacher"]),
    "teacher_checkpoint": Flag(unset=True),
    "episode_rule": Flag(name="--rule", choices=DATASET_RULES, unset=True, note=_BY_MODE["episode_rule"]),
    "forecast": Flag(choices=FORECASTS),
}


def cmd_dataset(args: argparse.Namespace) -> int:
    from era.train import dataset

    check_output(args.out, "dataset", args.force)
    cfg = config_from_args(_P if args.mode == "paper" else _D, args, _DATASET)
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


_TRAINING = {"epochs": Flag(positive=True), "seed": Flag()}
_PRETRAIN = {**_TRAINING, **common.BANK_FLAGS}


def cmd_pretrain(args: argparse.Namespace) -> int:

    check_output(args.out, "pretrain", args.force)
    tic = time.perf_counter()
    from era.train import dataset

    files = [f for f in args.data.split(",") if f]
    data = dataset.merge([dataset.load(f) for f in files]) if len(files) > 1 else files[0]
    _, result = build_and_save(data, args.out, config_from_args(PretrainConfig, args, _PRETRAIN),
                               progress=not args.quiet, fraction=args.fraction)
    r, f = result.report, result.report["final"]
    print(f"pretrained in {time.perf_counter() - tic:.1f} s on {r['train_pairs']} pairs "
          f"({r['heldout_pairs']} held out) -> {args.out}")
    print(f"  final losses: train {f['train_loss']:.4f} (metric {f['train_metric']:.4f}, imitation "
          f"{f['train_imitation']:.4f}); held-out {f['heldout_loss']:.4f} (metric {f['heldout_metric']:.4f}, "
          f"imitation {f['heldout_imitation']:.4f})")
    corr = r["heldout_latent_dphys_pearson"]
    print(f"  held-out Pearson(latent distance, D_phys) = {corr:.3f}" if corr is not None else
          "  held-out correlation: undefined")
    print(f"  bank {r['bank_size']} entries ({r['bank_ratio']:.1%} of {r['bank_pairs']} pairs), tau {r['tau']:.4g}, "
          f"max singular value of Psi "
          f"{r['psi_max_singular_value']:.4f}, one-step latent MSE {r['dynamics_one_step_mse']:.4g}, "
          f"bank actions the filter would reject {r['bank_own_action_rejected_fraction']:.1%}")
    c = r.get("index_choice")
    if c and c.get("criterion") == "decisions":
        names = {"hnsw_ef_search": "efSearch", "ivf_nprobe": "nprobe"}
        setting = f" {names.get(c['setting'], c['setting'])} {c['value']}" if c.get("setting") else ""
        print(f"  index {c['backend']}{setting}: {c['match_rate']:.3f} of the probe's decisions fly exact search's "
              f"fused command (recall@5 {c['recall_at_5']:.3f})")
    return 0


_BC = {"fraction": Flag(), **_TRAINING}


def cmd_train_bc(args: argparse.Namespace) -> int:
    from era.train import dataset
    from era.train.bc import save_bc, train_bc

    check_output(args.out, "train-bc", args.force)
    cfg = config_from_args(BCConfig, args, _BC)
    ds = dataset.load(args.data)
    tic = time.perf_counter()
    policy, history = train_bc(ds, cfg, progress=not args.quiet)
    save_bc(policy, history, args.out)
    f = history[-1]
    print(f"BC ({cfg.fraction:.0%} of the expert episodes, {policy.meta['pairs']} pairs) trained in "
          f"{time.perf_counter() - tic:.1f} s: train loss {f['train_loss']:.4f}, held-out {f['heldout_loss']:.4f}"
          f" -> {args.out}")
    return 0


_PPO = {"timesteps": Flag(positive=True), "n_envs": Flag(name="--envs", positive=True), "seed": Flag()}


def cmd_train_ppo(args: argparse.Namespace) -> int:
    from era.train.ppo import train_ppo

    check_output(args.out, "train-ppo", args.force)
    cfg = config_from_args(PPOConfig, args, _PPO)
    tic = time.perf_counter()
    result = train_ppo(cfg, args.out, progress=not args.quiet, fresh=args.force)
    wall = time.perf_counter() - tic
    last = result["curve"][-1] if result["curve"] else {}
    start = result["resumed_from"] or 0
    resumed = f" (resumed at step {start:,})" if result["resumed_from"] is not None else ""
    print(f"PPO trained to {result['timesteps_reached']:,} timesteps{resumed} in {wall / 60:.1f} min "
          f"({(result['timesteps_reached'] - start) / wall:,.0f} steps/s) -> {args.out}; "
          f"last evaluation: reward {last.get('eval_reward')}, success {last.get('eval_success_rate')}")
    return 0


_REFINE = {"episodes": Flag(), "save_every": Flag(positive=True), "seed": Flag(), "max_steps": Flag(positive=True)}
_REFINE_BANK = {"capacity": Flag(positive=True), "replacement": Flag(choices=REPLACEMENT_RULES)}
_REFINE_LEVERS = {"recalibrate_every": Flag(), "label": Flag(choices=REFINE_LABELS, unset=True, note="default: the mode's"),
                  "forecast": Flag(choices=FORECASTS, unset=True, note="default: the mode's")}


def cmd_refine(args: argparse.Namespace) -> int:
    from era.train.refine.run import refine

    check_output(args.out, "refine")
    cfg = config_from_args(refine_mode(args.mode), args, {**_REFINE, **_REFINE_BANK, **_REFINE_LEVERS},
                           use_rphys=not args.no_rphys)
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


def add_dataset(sub) -> None:
    d = common.command(sub, "dataset", "fly the teacher and write the demonstration data set ERA-0's bank is built "
                       "from", cmd_dataset)
    d.add_argument("--mode", choices=["default", "paper"], default="default",
                   help="default: the covering set (VPF under the expert spawner in 1/5 of the episodes and the "
                        f"curriculum's medium and extreme profiles in the rest, {_D.max_steps}-step limit, every step "
                        f"of every episode kept); paper: the paper's gentle expert set ({_P.episodes} episodes, "
                        f"{_P.max_steps} steps, expert spawner, VPF, goal-reaching episodes), bit for bit as before")
    add_flags(d, DatasetConfig, _DATASET)
    common.workers(d)
    common.out(d, "output file (.npz)")
    common.quiet(d)


def add_pretrain(sub) -> None:
    t = common.command(sub, "pretrain", "pretrain the encoder, build the bank, fit the latent dynamics", cmd_pretrain)
    t.add_argument("--data", required=True, help="expert data set from `era dataset`, or several (A.npz,B.npz: their "
                                                "pairs together, e.g. the covering set and a DAgger round's corrections)")
    common.out(t, "checkpoint folder")
    add_flags(t, PretrainConfig, _PRETRAIN)
    t.add_argument("--fraction", type=float, default=param_default(build_and_save, "fraction"),
                   help="share of the expert episodes to use, in (0, 1]")
    common.quiet(t)


def add_train_bc(sub) -> None:
    c = common.command(sub, "train-bc", "train the behavioural-cloning baseline on the expert data", cmd_train_bc)
    c.add_argument("--data", required=True, help="expert data set from `era dataset`")
    common.out(c, "model folder")
    add_flags(c, BCConfig, _BC)
    common.quiet(c)


def add_train_ppo(sub) -> None:
    o = common.command(sub, "train-ppo", "train the PPO baseline (stable-baselines3) under the curriculum "
                       "(re-running an unfinished run resumes)", cmd_train_ppo)
    add_flags(o, PPOConfig, _PPO)
    o.add_argument("--out", required=True,
                   help="model folder; re-running the same command (same settings) on its unfinished run resumes it "
                        f"from its last resume state (written about every {PPOConfig.checkpoint_every:,} steps); "
                        "a finished run is replaced only with --force")
    o.add_argument("--force", action="store_true",
                   help="start afresh at --out, replacing this command's own earlier or unfinished run there "
                        "(never anything else)")
    common.quiet(o)


def add_refine(sub) -> None:
    r = common.command(sub, "refine", "online refinement under the adversarial curriculum (re-running resumes)",
                       cmd_refine)
    r.add_argument("--checkpoint", required=True, help="the checkpoint to start from (e.g. from `era pretrain`)")
    add_flags(r, RefineConfig, _REFINE)
    r.add_argument("--no-rphys", action="store_true", help="never update Psi (the paper's w/o R_phys ablation)")
    add_flags(r, RefineConfig, _REFINE_BANK)
    r.add_argument("--mode", choices=list(REFINE_MODES), default="improved",
                   help="paper: the paper's algorithm (ERA's own safe actions grow the bank); improved: hindsight "
                        "labels from the sensing-limited oracle, progress-aware growth, stalls and a reliability gate")
    add_flags(r, RefineConfig, _REFINE_LEVERS)
    common.out(r, "run folder (re-running the same command resumes it)", force=False)
    common.quiet(r)
