"""``era ablate``: every refinement lever of issue #15 alone and together, in one table.

From one ERA-0 checkpoint (the *given* one, e.g. the demo's, built from the default covering VPF
data), each row of ``AblationConfig.rows`` is a variant (:data:`VARIANTS`): an ERA-0 *source* (the
given one, or one pretrained the same way on a data set the ablation generates: the paper's gentle
expert set, or a covering set of the VPF or the oracle teacher), the ERA settings it flies
with (the paper's pipeline, or with the coverage fallback), and the refinement levers on top of
the paper's refinement. Every variant is refined for ``refine.episodes`` episodes, and its ERA-0
and ERA-N are benchmarked beside the VPF teacher and the oracle ceiling on the powered protocol
(``AblationConfig.bench``: its seed is one no training stage uses; every row carries 95 %
intervals). Then ``ablation.md`` lists every row with its intervals, the paired comparisons of each
ERA-N with its own ERA-0 and with the VPF on the success rate, and the share of the VPF → oracle
gap each closes.

One implementation of each step: :func:`era.dataset.generate`, :func:`era.pretrain.build_checkpoint`,
:func:`era.refine.refine`, :func:`era.bench.protocol.run_methods`. Each step leaves its output
under ``OUT`` and is skipped when it is there (``refine`` resumes its own runs), so a killed
command resumes; ``OUT/ablation.json`` holds the configuration and the source checkpoint's
identity, and a folder holding another configuration is refused. The rows (and the worker count)
are not part of that identity: running more rows (or fewer) on the same folder adds them to what
is there.

Layout::

    OUT/ablation.json          the identity (config, source checkpoint's file hashes)
    OUT/data/{paper,vpf,oracle}.npz  generated data sets
    OUT/models/SOURCE/         ERA-0 checkpoints, one per (data, ERA settings)
    OUT/runs/ROW/              refinement runs (era refine's layout)
    OUT/bench/LABEL.json       each benchmarked method's rows and episodes
    OUT/results.json           every row and episode together; OUT/ablation.md the table
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .config import IMPROVED_REFINEMENT, AblationConfig, BenchConfig, to_dict
from .errors import InputError

FORMAT, VERSION = "era-ablation", 1
BENCH_FORMAT = "era-ablation-bench"

#: The ERA settings of the paper's pipeline: reliability only inside the softmax, no coverage fallback.
PAPER_ERA = {"reliability_floor": 0.0, "confidence_fallback": False}


@dataclass(frozen=True)
class Variant:
    """One ablation row: where its ERA-0 comes from and what it changes."""

    data: str = "given"
    """``given``: the given ERA-0; ``paper``: pretrained as it was on the paper's gentle expert set
    (``DatasetConfig.paper``); ``vpf`` / ``oracle``: on a covering data set of that teacher
    (``AblationConfig.dataset``)."""
    era: dict[str, Any] = field(default_factory=dict)
    """ERAConfig fields on top of :data:`PAPER_ERA` (the coverage fallback)."""
    levers: dict[str, Any] = field(default_factory=dict)
    """RefineConfig fields on top of the paper's refinement."""
    what: str = ""
    """One line for the table."""


_PROGRESS = {k: IMPROVED_REFINEMENT[k] for k in ("min_growth_speed", "min_growth_progress", "stall_steps")}
_FALLBACK = {"confidence_fallback": True}

#: Every row, by name (``AblationConfig.rows`` picks them).
VARIANTS: dict[str, Variant] = {
    "paper": Variant(data="paper", what="the paper's pipeline: its gentle expert data, its refinement (ERA's own "
                                        "safe actions grow the bank)"),
    "data-vpf": Variant(data="vpf", what="+ covering data, VPF teacher (ERA-0 pretrained on it)"),
    "data-oracle": Variant(data="oracle", what="+ covering data, sensing-limited oracle teacher"),
    "progress": Variant(levers=_PROGRESS, what="+ progress-aware growth (no hover / no-progress entries, stalls)"),
    "reliability": Variant(levers={"reliability_gate": IMPROVED_REFINEMENT["reliability_gate"]},
                           what="+ absolute reliability (candidates below the gate never used)"),
    "teacher": Variant(levers={"label": "teacher"}, what="+ teacher label (VPF residual for unsafe windows, DAgger)"),
    "hindsight": Variant(levers={"label": "hindsight"}, what="+ hindsight label (sensing-limited oracle, unsafe windows)"),
    "fallback": Variant(era=_FALLBACK, what="+ coverage fallback (VPF / brake below the confidence threshold)"),
    "improved": Variant(levers=IMPROVED_REFINEMENT, what="era refine --mode improved (hindsight + progress + gate)"),
    "all": Variant(data="oracle", era=_FALLBACK, levers=IMPROVED_REFINEMENT,
                   what="improved + covering oracle data + coverage fallback"),
}


def source_data(v: Variant, cfg: AblationConfig) -> str:
    """The variant's data, ``given`` when it is the data the given checkpoint was built from
    (``AblationConfig.given_data``: never pretrained twice)."""
    return "given" if v.data == cfg.given_data else v.data


def source_name(v: Variant, cfg: AblationConfig) -> str:
    """The ERA-0 a variant starts from: its data and ERA settings (``given``, ``oracle+fallback``, ...)."""
    return source_data(v, cfg) + ("+fallback" if v.era.get("confidence_fallback") else "")


def era0_label(v: Variant, cfg: AblationConfig) -> str:
    return f"era-0[{source_name(v, cfg)}]"


def variant_label(row: str, cfg: AblationConfig) -> str:
    return f"{row}@ep{cfg.refine.episodes}"


def _log(msg: str) -> None:
    print(f"[ablate] {msg}", flush=True)


# -- the steps ---------------------------------------------------------------------------------------


def _open(out: Path, source: Path, cfg: AblationConfig) -> None:
    """Write ``ablation.json``, or check that ``out`` holds this very ablation."""
    from . import checkpoint as ckpt_io
    from .io import read_json, read_manifest, write_json

    manifest = read_manifest(source, ckpt_io.FORMAT, ckpt_io.VERSION, "checkpoint")
    identity = json.loads(json.dumps({"format": FORMAT, "version": VERSION, "config": to_dict(cfg),
                                      "source_files": manifest["files"]}))
    path = out / "ablation.json"
    if path.is_file():
        existing = read_json(path, FORMAT, VERSION, "ablation")
        existing.pop("sha256", None)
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


def _data(out: Path, source: str, cfg: AblationConfig, progress: bool) -> Path:
    """The data set ``source`` names: ``paper`` (the paper's gentle set), ``vpf`` / ``oracle`` (covering)."""
    from . import dataset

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
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    path = out / "models" / source_name(v, cfg)
    if (path / "manifest.json").is_file():
        return path
    tic = time.perf_counter()
    data = None
    if source_data(v, cfg) != "given":
        data = _data(out, v.data, cfg, progress)
        with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn")) as pool:
            size = pool.submit(_build_source, path, given, data, v, cfg, progress).result()
    else:
        size = _build_source(path, given, data, v, cfg, progress)
    _log(f"ERA-0 {source_name(v, cfg)}: bank {size} in {time.perf_counter() - tic:.0f} s")
    return path


def _build_source(path: Path, given: Path, data: Path | None, v: Variant, cfg: AblationConfig,
                  progress: bool) -> int:
    """Write the variant's ERA-0 to ``path``: the given checkpoint, or one pretrained exactly as it was
    on ``data``, with the variant's ERA settings; returns its bank size."""
    from . import checkpoint as ckpt_io

    ckpt = ckpt_io.load(given)
    if data is not None:
        from . import dataset
        from .pretrain import build_checkpoint

        ckpt, _ = build_checkpoint(dataset.load(data), ckpt.pretrain, progress=progress)
    ckpt.era = replace(ckpt.era, **{**PAPER_ERA, **v.era})
    if ckpt.era.confidence_fallback and ckpt.calibration is None:  # a checkpoint from before the calibration
        from .confidence import calibrate

        ckpt.calibration = calibrate(ckpt.bank, ckpt.dynamics, ckpt.tau, ckpt.era, ckpt.pretrain.seed)
    ckpt.meta = {**ckpt.meta, "ablation_source": source_name(v, cfg)}
    ckpt_io.save(ckpt, path)
    return len(ckpt.bank)


def _refine(out: Path, row: str, source: Path, v: Variant, cfg: AblationConfig, progress: bool) -> Path:
    from .refine import checkpoint_name, refine

    run = out / "runs" / row
    final = run / checkpoint_name(cfg.refine.episodes)
    if not (final / "manifest.json").is_file():
        tic = time.perf_counter()
        episodes = refine(source, replace(cfg.refine, **v.levers), run, progress=progress)
        _log(f"refined {row}: {len(episodes)} episodes, bank {episodes[-1]['bank_size'] if episodes else '-'}, "
             f"{time.perf_counter() - tic:.0f} s (this process)")
    return final


def _bench(out: Path, label: str, name: str, options: dict[str, Any], bench: BenchConfig, progress: bool) -> dict:
    """One method's rows and episodes (``OUT/bench/LABEL.json``; the figures come once, for all)."""
    from .bench.protocol import MethodSpec, run_methods
    from .io import read_json, write_json

    path = out / "bench" / f"{label}.json"
    if not path.is_file():
        tic = time.perf_counter()
        result = run_methods([MethodSpec(label, name, options)], bench, progress=progress)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, {"format": BENCH_FORMAT, "version": 1, "label": label, "options": options,
                          "rows": result.rows, "episodes": result.episodes})
        _log(f"benchmarked {label}: {time.perf_counter() - tic:.0f} s")
    stored = read_json(path, BENCH_FORMAT, 1, f"benchmark of {label}")
    if any("collision_steps_per_flight" not in r for r in stored["rows"]):  # rows of an older ERA: recomputed
        from .bench.metrics import block_row, episodes_of

        stored["rows"] = [block_row(r["method"], r["block"], episodes_of(stored["episodes"], r["method"], r["block"])[1],
                                    bank_size=r.get("bank_size"), checkpoint_episodes=r.get("refinement_episodes"),
                                    bench=bench) for r in stored["rows"]]
    return stored


# -- the run -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AblationResult:
    rows: list[dict[str, Any]]
    episodes: list[dict[str, Any]]
    comparisons: list[dict[str, Any]]
    out: Path


def ablate(checkpoint: str | os.PathLike, cfg: AblationConfig, out: str | os.PathLike,
           progress: bool = True) -> AblationResult:
    """Build, refine and benchmark every row of ``cfg`` from the ERA-0 at ``checkpoint`` into ``out``
    (resuming whatever is there); returns the rows, episodes and paired comparisons."""
    from .bench.protocol import BenchResult
    from .bench.report import write_results
    from .io import write_json, write_text
    from .outputs import check_output

    out = check_output(out, "ablate")
    given = Path(checkpoint)
    _open(out, given, cfg)
    # specs: references, then each distinct ERA-0, then each variant's ERA-N
    specs: list[tuple[str, str, dict[str, Any]]] = [(m, m, {}) for m in cfg.references]
    seen: set[str] = set()
    runs: list[tuple[str, Variant, Path]] = []
    for row in cfg.rows:
        v = VARIANTS[row]
        src = _source(out, given, v, cfg, progress)
        if source_name(v, cfg) not in seen:
            seen.add(source_name(v, cfg))
            specs.append((era0_label(v, cfg), "era", {"checkpoint": str(src)}))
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
    write_results(BenchResult(rows, episodes), out, {"ablation": to_dict(cfg), "source": str(given)})
    write_json(out / "comparisons.json", {"format": "era-ablation-comparisons", "version": 1,
                                          "comparisons": comparisons})
    write_text(out / "ablation.md", format_ablation(rows, comparisons, cfg))
    return AblationResult(rows, episodes, comparisons, out)


def compare(rows: list[dict[str, Any]], episodes: list[dict[str, Any]], cfg: AblationConfig) -> list[dict[str, Any]]:
    """Paired comparisons of every ERA-N, per block: its success rate with its ERA-0's (``>``) and
    the VPF's (``>``), its collision steps per flight with the VPF's (``<``), and the share of the
    VPF → oracle success gap it closes."""
    from .bench.metrics import compare_methods

    by = {(r["method"], r["block"]): r for r in rows}
    out = []
    for row in cfg.rows:
        v, label = VARIANTS[row], variant_label(row, cfg)
        for block in cfg.bench.blocks:
            item: dict[str, Any] = {"row": row, "method": label, "block": block}
            for key, other, metric, claim in (("vs_era0", era0_label(v, cfg), "success_rate", ">"),
                                              ("vs_vpf", "vpf", "success_rate", ">"),
                                              ("collision_steps_vs_vpf", "vpf", "collision_steps_per_flight", "<")):
                c = compare_methods(episodes, block, label, other, metric, claim, cfg.bench)
                item[key] = {"other": other, "a": c.a, "b": c.b, "difference": c.difference,
                             "ci95": None if c.ci95 is None else list(c.ci95), "verdict": c.verdict}
            vpf, ceiling, mine = (by.get((m, block), {}).get("success_rate") for m in ("vpf", "oracle", label))
            gap = None if None in (vpf, ceiling, mine) or ceiling == vpf else (mine - vpf) / (ceiling - vpf)
            item["vpf_oracle_gap_closed"] = gap
            out.append(item)
    return out


def _rate(r: dict[str, Any], key: str) -> str:
    v, ci = r.get(key), r.get(f"{key}_ci95")
    if v is None:
        return "–"
    f = ".1f" if key == "collision_steps_per_flight" else ".3f"  # a count per flight, not a rate
    return f"{v:{f}} [{ci[0]:{f}}, {ci[1]:{f}}]" if ci else f"{v:{f}}"


#: ``ablation_table``'s columns: header, then the row key each cell shows (with its interval).
ROW_COLUMNS = (("success", "success_rate"), ("collision", "collision_rate"), ("goal reach", "goal_reach_rate"),
               ("crash-free", "crash_free_rate"), ("deadlock", "deadlock_rate"),
               ("collision steps / flight", "collision_steps_per_flight"))
COMPARISON_HEADER = ["block", "method", "success vs its ERA-0", "success vs VPF", "collision steps / flight vs VPF",
                     "VPF→oracle gap closed"]


def ablation_table(rows: list[dict[str, Any]], block: str) -> tuple[list[str], list[list[str]]]:
    """One block's rows as (header, body) cells: every rate with its interval, steps, bank size
    (``ablation.md`` and the reproduction report render the same cells)."""
    head = ["method", *(h for h, _ in ROW_COLUMNS), "steps", "bank"]
    body = [[r["method"], *(_rate(r, key) for _, key in ROW_COLUMNS), f"{r['avg_steps']:.0f}",
             str(r.get("bank_size") or "–")] for r in rows if r["block"] == block]
    return head, body


def comparison_table(comparisons: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """The paired comparisons as (header, body) cells."""
    def cell(c: dict[str, Any], f: str = "+.3f") -> str:
        if c["difference"] is None:
            return "–"
        ci = c["ci95"]
        return (f"{c['difference']:{f}}" + (f" [{ci[0]:{f}}, {ci[1]:{f}}]" if ci else "") + f" {c['verdict']}")

    body = [[c["block"], c["method"], cell(c["vs_era0"]), cell(c["vs_vpf"]), cell(c["collision_steps_vs_vpf"], "+.1f"),
             "–" if c["vpf_oracle_gap_closed"] is None else f"{c['vpf_oracle_gap_closed']:+.2f}"] for c in comparisons]
    return COMPARISON_HEADER, body


def _markdown(head: list[str], body: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |",
            *("| " + " | ".join(row) + " |" for row in body)]


def format_ablation(rows: list[dict[str, Any]], comparisons: list[dict[str, Any]], cfg: AblationConfig) -> str:
    """``ablation.md``: the rows with their intervals, then the paired comparisons."""
    b = cfg.bench
    lines = ["# ERA refinement ablation (issue #15)\n",
             f"{cfg.refine.episodes} refinement episodes per row (seed {cfg.refine.seed}); benchmark: "
             f"{b.episodes} episodes per block, {b.max_steps}-step limit, protocol seed {b.seed} (no training stage "
             "uses it); [lo, hi] = 95 % bootstrap interval over episodes.\n"]
    for row in cfg.rows:
        lines.append(f"- `{row}`: {VARIANTS[row].what}")
    for block in b.blocks:
        lines += [f"\n## {block}\n", *_markdown(*ablation_table(rows, block))]
    lines += ["\n## Paired comparisons (same episodes)\n", *_markdown(*comparison_table(comparisons))]
    return "\n".join(lines) + "\n"
