"""``era latency``, ``scale`` and ``soak``: what a checkpoint costs in time and memory."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from era.artifacts.outputs import check_output
from era.cli import common
from era.cli.flags import Flag, add_flags, config_from_args, non_negative_int, param_default, positive_int
from era.errors import InputError
from era.eval.perf.latency import measure_latency
from era.reproduce.config import ReproduceConfig
from era.retrieval.config import INDEX_KINDS, IndexConfig
from era.train.refine.config import RefineConfig

_LATENCY = {
    "latency_batches": Flag(name="--batch", positive=True),
    "latency_iterations": Flag(name="--iterations", positive=True),
    "latency_warmup": Flag(name="--warmup"),
}


def cmd_latency(args: argparse.Namespace) -> int:
    from era.eval.perf.latency import format_latency, write_latency
    from era.retrieval.checkpoint import load

    check_output(args.out, "latency", args.force)
    ckpt = load(args.checkpoint, backend=args.index)
    report = measure_latency(ckpt, tuple(args.batch), args.threads, batch_threads=args.batch_threads or os.cpu_count() or 1,
                             warmup=args.warmup, iters=args.iterations, progress=not args.quiet)
    report["checkpoint"] = args.checkpoint
    write_latency(report, args.out)
    print(format_latency(report))
    print(f"-> {args.out}/latency.json, latency.txt, latency.png")
    return 0


_SEARCHABLE = [k for k in INDEX_KINDS if k != "auto"]
_SCALE = {
    "scale_sizes": Flag(name="--sizes", positive=True),
    "scale_backends": Flag(name="--index", note=f"comma-separated, among {', '.join(_SEARCHABLE)}"),
}
_INDEX = {name: Flag(positive=True) for name in ("hnsw_ef_search", "ivf_nlist", "ivf_nprobe", "ivf_train_per_list",
                                                 "pq_m", "rerank_factor")}


def cmd_scale(args: argparse.Namespace) -> int:
    from era.eval.perf.scale import format_scale, measure_scale, write_scale
    from era.retrieval.checkpoint import load

    check_output(args.out, "scale", args.force)
    bad = [k for k in args.index if k not in _SEARCHABLE]
    if bad:
        raise InputError(f"--index: unknown {', '.join(map(repr, bad))}; expected some of {', '.join(_SEARCHABLE)}")
    ckpt = Path(args.checkpoint)
    siblings = sorted((p for p in ckpt.parent.glob("ep[0-9][0-9][0-9]*") if (p / "manifest.json").is_file()),
                      key=lambda p: int(p.name[2:]))
    paths = siblings if ckpt in siblings else [ckpt]
    banks = [(p.name, load(p).bank) for p in paths]
    index = config_from_args(IndexConfig, args, _INDEX, threads=1)
    rows = measure_scale(banks, tuple(args.sizes), tuple(args.index), index, progress=not args.quiet)
    write_scale(rows, paths, args.out)
    print(format_scale(rows))
    print(f"-> {args.out}/scale.json, scale.png")
    return 0


#: ``era soak`` without ``--episodes`` or ``--minutes``: refinement episodes to run.
SOAK_EPISODES = 200

_SOAK = {
    "capacity": Flag("bank capacity (default: the checkpoint's bank size)", positive=True),
    "seed": Flag(),
    "max_steps": Flag(positive=True),
}


def cmd_soak(args: argparse.Namespace) -> int:
    from era.eval.perf.soak import format_soak, soak

    check_output(args.out, "soak", args.force)
    episodes = args.episodes if (args.episodes is not None or args.minutes is not None) else SOAK_EPISODES
    result = soak(args.checkpoint, episodes, args.out, capacity=args.capacity, seed=args.seed,
                  max_steps=args.max_steps, progress=not args.quiet, index=args.index, minutes=args.minutes)
    print(format_soak(result))
    print(f"-> {args.out}/soak.json, soak.png")
    return 0


def add_latency(sub) -> None:
    la = common.command(sub, "latency", "per-stage decision latency (Table IV) and static footprint", cmd_latency)
    la.add_argument("--checkpoint", required=True, help="ERA checkpoint folder")
    common.out(la, "output folder (latency.json, latency.txt)")
    common.index(la, "retrieval index to deploy with (default: the checkpoint's own; auto: the cheapest whose decisions "
                     "match exact search)")
    add_flags(la, ReproduceConfig, _LATENCY)
    la.add_argument("--threads", type=positive_int, default=param_default(measure_latency, "threads"),
                    help="threads for single decisions")
    la.add_argument("--batch-threads", type=non_negative_int, default=0,
                    help="threads for batched decisions (0: every core)")
    common.quiet(la)


def add_scale(sub) -> None:
    sc = common.command(sub, "scale", "bank size vs memory, retrieval latency and recall (Table V, Fig. 9)", cmd_scale)
    sc.add_argument("--checkpoint", required=True, help="a checkpoint; its sibling ep* checkpoints are included")
    common.out(sc, "output folder (scale.json, scale.png)")
    add_flags(sc, ReproduceConfig, _SCALE)
    add_flags(sc, IndexConfig, _INDEX)
    common.quiet(sc)


def add_soak(sub) -> None:
    so = common.command(sub, "soak", "refinement at bank capacity for a long stretch: memory and latency over time",
                        cmd_soak)
    so.add_argument("--checkpoint", required=True, help="ERA checkpoint folder")
    so.add_argument("--episodes", type=positive_int, default=None,
                    help=f"refinement episodes (with --minutes: at most this many; default {SOAK_EPISODES} without "
                         "--minutes)")
    so.add_argument("--minutes", type=float, default=None, help="run episodes until this much wall time has passed")
    common.index(so, "retrieval index (default: the checkpoint's own); hnsw exercises the index's in-place replacement")
    add_flags(so, RefineConfig, _SOAK)
    common.out(so, "output folder (soak.json, soak.png, the transition log)")
    common.quiet(so)
