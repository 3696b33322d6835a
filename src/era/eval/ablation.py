"""``era ablate``: every refinement or verification lever alone and together, in one table.

From one ERA-0 checkpoint (the *given* one, e.g. the demo's, built from the default covering VPF
data), each row of ``AblationConfig.rows`` is a variant (:data:`VARIANTS`): an ERA-0 *source* (the
given one, or one pretrained the same way on a data set the ablation generates: the paper's gentle
expert set, or a covering set of the VPF or the oracle teacher), the ERA settings it flies
with (the paper's pipeline, or with the coverage fallback), and the refinement levers on top of
the paper's refinement. Every variant is refined for ``refine.episodes`` episodes (a decision-time
row, such as verification alone, is its ERA-0 and is read beside the unverified deployed ERA-0 and the
paper's ERA), and its ERA-0 and ERA-N are benchmarked beside the VPF teacher, the deployable planner
and the oracle ceiling on the powered protocol
(``AblationConfig.bench``: its seed is one no training stage uses; every row carries 95 %
intervals). Then ``ablation.md`` lists every row with its intervals, the paired comparisons of each
row with its ERA-0, the VPF and the planner, and the share of the VPF → oracle gap each closes.

One implementation of each step: :func:`era.train.dataset.generate`, :func:`era.train.pretrain.build_checkpoint`,
:func:`era.train.refine.refine`, :func:`era.eval.protocol.run_methods`. Each step leaves its output
under ``OUT`` and is skipped when it is there (``refine`` resumes its own runs), so a killed
command resumes; ``OUT/ablation.json`` holds the configuration and the source checkpoint's
identity, and a folder holding another configuration is refused. The rows (and the worker count)
are not part of that identity: running more rows (or fewer) on the same folder adds them to what
is there.

Layout::

    OUT/ablation.json          the identity (config, source checkpoint's file hashes)
    OUT/data/{paper,vpf,oracle,planner}.npz  generated data sets (SOURCE.npz: a DAgger round's corrections)
    OUT/models/SOURCE/         ERA-0 checkpoints, one per (data, ERA settings)
    OUT/runs/ROW/              refinement runs (era refine's layout)
    OUT/bench/LABEL.json       each benchmarked method's rows and episodes
    OUT/results.json           every row and episode together; OUT/ablation.md the table
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from era.artifacts import checkpoint as ckpt_io
from era.artifacts.io import read_json, read_manifest, write_json, write_text
from era.artifacts.outputs import check_output
from era.config import to_dict
from era.errors import InputError
from era.eval import protocol
from era.eval.ablation_table import compare, format_ablation
from era.eval.ablation_variants import (
    VARIANTS,
    Variant,
    baselines,
    era0_label,
    source_data,
    source_name,
    variant_label,
)
from era.eval.config import AblationConfig, BenchConfig
from era.eval.metrics import block_row, episodes_of
from era.eval.report import write_results
from era.retrieval.calibration import calibrate
from era.retrieval.config import PAPER_ERA
from era.train import dataset, pretrain
from era.train import refine as refinement
from era.train.dagger import dagger, in_fresh_process
from era.train.refine_state import checkpoint_name

FORMAT, VERSION = "era-ablation", 1
BENCH_FORMAT = "era-ablation-bench"

def _log(msg: str) -> None:
    print(f"[ablate] {msg}", flush=True)


# -- the steps ---------------------------------------------------------------------------------------


def _open(out: Path, source: Path, cfg: AblationConfig) -> None:
    """Write ``ablation.json``, or check that ``out`` holds this very ablation."""
    manifest = read_manifest(source, ckpt_io.FORMAT, ckpt_io.VERSION, "checkpoint")
    identity = json.loads(json.dumps({"format": FORMAT, "version": VERSION, "config": to_dict(cfg),
                                      "source_files": manifest["files"]}))
    path = out / "ablation.json"
    if path.is_file():
        existing = read_json(path, FORMAT, VERSION, "ablation")
        existing.pop("sha256", None)
        existing["config"] = _adopt_new_defaults(existing["config"], identity["config"],
                                                 json.loads(json.dumps(to_dict(AblationConfig()))))
        if _comparable(existing) != _comparable(identity):
            raise InputError(f"--out {out}: holds an ablation of another configuration or checkpoint; use a new folder")
    else:
        out.mkdir(parents=True, exist_ok=True)
        write_json(path, identity)


def _comparable(identity: dict) -> dict:
    """The identity less what changes no number: the rows (a folder takes more rows, or fewer, of the
    same ablation) and the benchmark's worker count."""
    config = {k: v for k, v in identity["config"].items() if k != "rows"}
    config["bench"] = {k: v for k, v in config["bench"].items() if k != "workers"}
    return {**identity, "config": config}


def _adopt_new_defaults(existing: Any, current: Any, default: Any) -> Any:
    """``existing`` with every config field it predates filled in, where this run leaves that field at
    its default: a field added since changes no number of a folder that never set it."""
    if not (isinstance(existing, dict) and isinstance(current, dict)):
        return existing
    out = dict(existing)
    for key, value in current.items():
        d = default.get(key) if isinstance(default, dict) else None
        if key not in existing:
            if value == d:
                out[key] = value
        else:
            out[key] = _adopt_new_defaults(existing[key], value, d)
    return out


def _data(out: Path, source: str, cfg: AblationConfig, progress: bool) -> Path:
    """The data set ``source`` names: ``paper`` (the paper's gentle set), ``vpf`` / ``oracle`` (covering)."""
    path = out / "data" / f"{source}.npz"
    if not path.is_file():
        tic = time.perf_counter()
        config = cfg.paper_dataset if source == "paper" else replace(cfg.dataset, teacher=source)
        ds = dataset.generate(config, workers=cfg.bench.workers, progress=progress)
        path.parent.mkdir(parents=True, exist_ok=True)
        dataset.save(ds, path)
        _log(f"data set ({source}): {len(ds)} pairs in {time.perf_counter() - tic:.0f} s")
    return path


def _source(out: Path, given: Path, v: Variant, cfg: AblationConfig, progress: bool) -> Path:
    """The variant's ERA-0 checkpoint (built once per source). A source pretrained on generated data
    is built in a fresh interpreter: PyTorch first used in a process that has already forked worker
    pools and run FAISS's OpenMP (``era reproduce`` reaches the ablation that way) can crash."""
    path = out / "models" / source_name(v, cfg)
    if (path / "manifest.json").is_file():
        return path
    if v.retrain_rounds:
        return _retrained(out, given, v, cfg, progress)
    tic = time.perf_counter()
    data: tuple[Path, ...] = ()
    if source_data(v, cfg) != "given":
        data = (_data(out, v.data, cfg, progress),)
    size = _build(path, given, data, v, cfg, progress)
    _log(f"ERA-0 {source_name(v, cfg)}: bank {size} in {time.perf_counter() - tic:.0f} s")
    return path


def _retrained(out: Path, given: Path, v: Variant, cfg: AblationConfig, progress: bool) -> Path:
    """DAgger on the variant's ERA-0: round r flies the last ERA-0 (verified) on the data set's
    episodes under seed ``dataset.seed + r``, keeps the decisions its check corrected
    (``OUT/data/SOURCE.npz``), and pretrains ``OUT/models/SOURCE`` anew on the given checkpoint's data
    plus every round's corrections. Returns the last round's checkpoint."""
    if cfg.given_data is None:
        raise InputError(f"ablation row with {v.retrain_rounds} re-pretraining rounds: it needs the data the given "
                         "checkpoint was built from (given_data), not None")
    start = _source(out, given, replace(v, retrain_rounds=0), cfg, progress)

    def name(r: int) -> str:
        return source_name(replace(v, retrain_rounds=r), cfg)

    def build(data: tuple[Path, ...], path: Path) -> int:
        return _build(path, given, data, v, cfg, progress)

    rounds = dagger(start, [_data(out, cfg.given_data, cfg, progress)], v.retrain_rounds, cfg.dataset,
                    corrections_path=lambda r: out / "data" / f"{name(r)}.npz",
                    checkpoint_path=lambda r: out / "models" / name(r), build=build, workers=cfg.bench.workers,
                    progress=progress, log=_log)
    return rounds[-1].checkpoint


def _build(path: Path, given: Path, data: tuple[Path, ...], v: Variant, cfg: AblationConfig, progress: bool) -> int:
    """:func:`_build_source`, in a fresh interpreter when it pretrains."""
    if not data:
        return _build_source(path, given, data, v, cfg, progress)
    return in_fresh_process(_build_source, path, given, data, v, cfg, progress)


def _build_source(path: Path, given: Path, data: tuple[Path, ...], v: Variant, cfg: AblationConfig,
                  progress: bool) -> int:
    """Write the variant's ERA-0 to ``path``: the given checkpoint, or one pretrained exactly as it was
    on ``data`` (several: their pairs together), with the variant's ERA settings; returns its bank size."""
    ckpt = ckpt_io.load(given)
    if data:
        pairs = dataset.merge([dataset.load(p) for p in data])
        ckpt, _ = pretrain.build_checkpoint(pairs, ckpt.pretrain, progress=progress)
    ckpt.era = replace(ckpt.era, **{**PAPER_ERA, **v.era})
    if ckpt.era.confidence_fallback and ckpt.calibration is None:  # a checkpoint from before the calibration
        ckpt.calibration = calibrate(ckpt.bank, ckpt.dynamics, ckpt.tau, ckpt.era, ckpt.pretrain.seed)
    ckpt.meta = {**ckpt.meta, "ablation_source": source_name(v, cfg)}
    ckpt_io.save(ckpt, path)
    return len(ckpt.bank)


def _refine(out: Path, row: str, source: Path, v: Variant, cfg: AblationConfig, progress: bool) -> Path:
    """The variant's refinement run (``OUT/runs/ROW``), resumed or run; returns its last checkpoint."""
    run = out / "runs" / row
    final = run / checkpoint_name(cfg.refine.episodes)
    if not (final / "manifest.json").is_file():
        tic = time.perf_counter()
        episodes = refinement.refine(source, replace(cfg.refine, **v.levers), run, progress=progress)
        _log(f"refined {row}: {len(episodes)} episodes, bank {episodes[-1]['bank_size'] if episodes else '-'}, "
             f"{time.perf_counter() - tic:.0f} s (this process)")
    return final


def _bench(out: Path, label: str, name: str, options: dict[str, Any], bench: BenchConfig, progress: bool) -> dict:
    """One method's rows and episodes (``OUT/bench/LABEL.json``; the figures come once, for all)."""
    path = out / "bench" / f"{label}.json"
    if not path.is_file():
        tic = time.perf_counter()
        result = protocol.run_methods([protocol.MethodSpec(label, name, options)], bench, progress=progress)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, {"format": BENCH_FORMAT, "version": 1, "label": label, "options": options,
                          "rows": result.rows, "episodes": result.episodes})
        _log(f"benchmarked {label}: {time.perf_counter() - tic:.0f} s")
    stored = read_json(path, BENCH_FORMAT, 1, f"benchmark of {label}")
    if any("collision_steps_per_flight" not in r for r in stored["rows"]):  # rows of an older ERA: recomputed
        stored["rows"] = [block_row(r["method"], r["block"], episodes_of(stored["episodes"], r["method"], r["block"])[1],
                                    bank_size=r.get("bank_size"), checkpoint_episodes=r.get("refinement_episodes"),
                                    bench=bench) for r in stored["rows"]]
    return stored


# -- the run -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AblationResult:
    """What :func:`ablate` built: every row and episode, the paired comparisons, and the folder."""

    rows: list[dict[str, Any]]
    episodes: list[dict[str, Any]]
    comparisons: list[dict[str, Any]]
    out: Path


def ablate(checkpoint: str | os.PathLike, cfg: AblationConfig, out: str | os.PathLike,
           progress: bool = True) -> AblationResult:
    """Build, refine and benchmark every row of ``cfg`` from the ERA-0 at ``checkpoint`` into ``out``
    (resuming whatever is there); returns the rows, episodes and paired comparisons."""
    out = check_output(out, "ablate")
    given = Path(checkpoint)
    _open(out, given, cfg)
    # specs: references, then each distinct ERA-0, then each variant's ERA-N
    specs: list[tuple[str, str, dict[str, Any]]] = [(m, m, {}) for m in cfg.references]
    seen: set[str] = set()
    runs: list[tuple[str, Variant, Path]] = []
    for row in cfg.rows:
        v = VARIANTS[row]
        for w in (v, *baselines(v)):
            src = _source(out, given, w, cfg, progress)
            if source_name(w, cfg) not in seen:
                seen.add(source_name(w, cfg))
                specs.append((era0_label(w, cfg), "era", {"checkpoint": str(src)}))
            if w is v and v.refined:
                runs.append((row, v, src))
    for row, v, src in runs:
        final = _refine(out, row, src, v, cfg, progress)
        specs.append((variant_label(row, cfg), "era", {"checkpoint": str(final)}))
    rows, episodes = [], []
    for label, name, options in specs:
        r = _bench(out, label, name, options, cfg.bench, progress)
        rows += r["rows"]
        episodes += r["episodes"]
    rows.sort(key=lambda r: (cfg.bench.blocks.index(r["block"]), [s[0] for s in specs].index(r["method"])))
    comparisons = compare(rows, episodes, cfg)
    write_results(protocol.BenchResult(rows, episodes), out, {"ablation": to_dict(cfg), "source": str(given)})
    write_json(out / "comparisons.json", {"format": "era-ablation-comparisons", "version": 1,
                                          "comparisons": comparisons})
    write_text(out / "ablation.md", format_ablation(rows, comparisons, cfg))
    return AblationResult(rows, episodes, comparisons, out)


