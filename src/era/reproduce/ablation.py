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
:func:`era.train.refine.run.refine`, :func:`era.eval.protocol.run_methods`. Each step leaves its output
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
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from era.artifacts.io import read_json, read_manifest, write_json, write_text
from era.artifacts.outputs import check_output
from era.artifacts.tables import markdown_table
from era.config import to_dict
from era.errors import InputError
from era.eval import protocol
from era.eval.config import BenchConfig
from era.eval.metrics import block_row, compare_methods, episodes_of
from era.eval.report import write_results
from era.reproduce.config import AblationConfig
from era.retrieval import checkpoint as ckpt_io
from era.retrieval.calibration import calibrate
from era.retrieval.config import PAPER_ERA, ERAConfig, VerifyConfig
from era.train import dataset, pretrain
from era.train.dagger import dagger, in_fresh_process
from era.train.refine import run as refinement
from era.train.refine.config import IMPROVED_REFINEMENT
from era.train.refine.state import checkpoint_name


@dataclass(frozen=True)
class Variant:
    """One ablation row: where its ERA-0 comes from and what it changes."""

    data: str = "given"
    """``given``: the given ERA-0; ``paper``: pretrained as it was on the paper's gentle expert set
    (``DatasetConfig.paper``); ``vpf`` / ``oracle`` / ``planner``: on a covering data set of that teacher
    (``AblationConfig.dataset``)."""
    era: dict[str, Any] = field(default_factory=dict)
    """ERAConfig fields on top of :data:`era.retrieval.config.PAPER_ERA` (the coverage fallback)."""
    levers: dict[str, Any] = field(default_factory=dict)
    """RefineConfig fields on top of the paper's refinement."""
    what: str = ""
    """One line for the table."""
    refined: bool = True
    """False: the row is its ERA-0 alone (a decision-time lever needs no refinement to be measured)."""
    retrain_rounds: int = 0
    """DAgger rounds on its ERA-0: each flies the last ERA-0, verified, on new data-set episodes, adds the
    decisions the check corrected (labelled with what flew) to the data, and pretrains anew on all of it."""


_PROGRESS = {k: IMPROVED_REFINEMENT[k] for k in ("min_growth_speed", "min_growth_progress", "stall_steps")}
_FALLBACK = {"confidence_fallback": True}
#: The deployed ERA's settings beside the paper's (the gate and the fallback), unverified ...
DEPLOYED_UNVERIFIED: dict[str, Any] = {**{k: getattr(ERAConfig(), k) for k in PAPER_ERA}, "verify": False}
#: ... and verified, with or without the wide search (the search where every retrieved candidate is predicted to
#: collide, as the ablation was first measured).
_VERIFIED = {**DEPLOYED_UNVERIFIED, "verify": True, "verification": VerifyConfig(search_trigger="contact")}
_VERIFIED_NOSEARCH = {**_VERIFIED, "verification": VerifyConfig(search=False)}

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
    "verify": Variant(era=_VERIFIED_NOSEARCH, refined=False,
                      what="the deployed ERA-0, every candidate checked against the event list's forecast (no search: "
                           "the safer of the nominal and a brake when every retrieved candidate collides)"),
    "verify+search": Variant(era=_VERIFIED, refined=False,
                             what="+ the planner's wide search when every retrieved candidate is predicted to collide "
                                  "(the deployed ERA-0)"),
    "verify+corrections": Variant(era=_VERIFIED, levers=IMPROVED_REFINEMENT,
                                  what="+ improved refinement, whose corrections (overridden and searched decisions) "
                                       "become entries and whose overridden proposals lose reliability"),
    "verify+planner-data": Variant(data="planner", era=_VERIFIED, refined=False,
                                   what="verify+search, pretrained on the planner's covering data"),
    "verify+retrain": Variant(era=_VERIFIED, refined=False, retrain_rounds=2,
                              what="verify+search, re-pretrained (encoder, bank, dynamics) on its data plus its own "
                                   "corrections, 2 DAgger rounds"),
    "verify+all": Variant(data="planner", era=_VERIFIED, levers=IMPROVED_REFINEMENT,
                          what="verify+corrections, pretrained on the planner's covering data"),
}

#: The ERA-0s a verification row is read against: the deployed one unverified, and the paper's
#: pipeline on the same checkpoint.
UNVERIFIED_ERA0 = Variant(era=DEPLOYED_UNVERIFIED, what="the deployed ERA-0, unverified")
PAPER_ERA0 = Variant(what="the paper's ERA on the given ERA-0")


def source_data(v: Variant, cfg: AblationConfig) -> str:
    """The variant's data, ``given`` when it is the data the given checkpoint was built from
    (``AblationConfig.given_data``: never pretrained twice)."""
    return "given" if v.data == cfg.given_data else v.data


def source_name(v: Variant, cfg: AblationConfig) -> str:
    """The ERA-0 a variant starts from: its data and ERA settings (``given``, ``oracle+fallback``,
    ``given+fallback+gate+verify+search``, ...)."""
    era = v.era
    flags = [name for name, on in (("fallback", era.get("confidence_fallback")),
                                   ("gate", era.get("reliability_floor", 0.0) > 0), ("verify", era.get("verify"))) if on]
    if era.get("verify") and era.get("verification", VerifyConfig()).search:
        flags.append("search")
    if v.retrain_rounds:
        flags.append(f"retrain{v.retrain_rounds}")
    return "+".join([source_data(v, cfg), *flags])


def baselines(v: Variant) -> tuple[Variant, ...]:
    """The ERA-0s benchmarked beside a row besides its own: a row without refinement is read against
    the unverified deployed ERA-0 and the paper's ERA."""
    return () if v.refined else (UNVERIFIED_ERA0, PAPER_ERA0)


def baseline(v: Variant) -> Variant:
    """The ERA-0 a row's "vs its ERA-0" verdict compares with: its own, or for a row without refinement,
    the unverified deployed ERA-0 (what the decision-time lever adds)."""
    return v if v.refined else UNVERIFIED_ERA0


def row_label(row: str, cfg: AblationConfig) -> str:
    """The results' label a row is read by: its ERA-N, or its ERA-0 for a row without refinement."""
    v = VARIANTS[row]
    return variant_label(row, cfg) if v.refined else era0_label(v, cfg)


def era0_label(v: Variant, cfg: AblationConfig) -> str:
    """The results' label of a variant's ERA-0 (``era-0[SOURCE]``)."""
    return f"era-0[{source_name(v, cfg)}]"


def variant_label(row: str, cfg: AblationConfig) -> str:
    """The results' label of a row's refined ERA-N (``ROW@epN``)."""
    return f"{row}@ep{cfg.refine.episodes}"

#: Each row's paired verdicts: key, the method compared with (``era0``: the row's ERA-0), metric, claim.
VERDICTS = (("vs_era0", "era0", "success_rate", ">"), ("vs_vpf", "vpf", "success_rate", ">"),
            ("collision_steps_vs_vpf", "vpf", "collision_steps_per_flight", "<"),
            ("vs_planner", "planner", "success_rate", ">"),
            ("collision_steps_vs_planner", "planner", "collision_steps_per_flight", "<"))


def compare(rows: list[dict[str, Any]], episodes: list[dict[str, Any]], cfg: AblationConfig) -> list[dict[str, Any]]:
    """Paired comparisons of every row (its ERA-N, or its ERA-0 for a decision-time row), per block: its
    success rate with its ERA-0's and the VPF's and the planner's (``>``), its collision steps per flight
    with the VPF's and the planner's (``<``), and the share of the VPF → oracle success gap it closes.
    A reference the ablation does not fly (``AblationConfig.references``) has no verdict."""
    by = {(r["method"], r["block"]): r for r in rows}
    out = []
    for row in cfg.rows:
        label, era0 = row_label(row, cfg), era0_label(baseline(VARIANTS[row]), cfg)
        for block in cfg.bench.blocks:
            item: dict[str, Any] = {"row": row, "method": label, "block": block}
            for key, other, metric, claim in VERDICTS:
                other = era0 if other == "era0" else other
                if (other, block) not in by:
                    continue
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
#: A verified ERA's columns too (``–`` for a method that verifies nothing).
VERIFY_COLUMNS = (("unsafe proposals", "unsafe_proposal_rate"), ("overrides", "override_rate"),
                  ("searches", "search_rate"), ("scored / decision", "candidates_scored_per_decision"))
COMPARISON_HEADER = ["block", "method", "success vs its ERA-0", "success vs VPF", "collision steps / flight vs VPF",
                     "success vs planner", "collision steps / flight vs planner", "VPF→oracle gap closed"]


def ablation_table(rows: list[dict[str, Any]], block: str) -> tuple[list[str], list[list[str]]]:
    """One block's rows as (header, body) cells: every rate with its interval, steps, bank size
    (``ablation.md`` and the reproduction report render the same cells)."""
    mine = [r for r in rows if r["block"] == block]
    extra = tuple(c for c in VERIFY_COLUMNS if any(r.get(c[1]) is not None for r in mine))
    head = ["method", *(h for h, _ in ROW_COLUMNS + extra), "steps", "bank"]
    body = [[r["method"], *(_rate(r, key) for _, key in ROW_COLUMNS),
             *("–" if r.get(key) is None else f"{r[key]:.{1 if key.startswith('candidates') else 3}f}" for _, key in extra),
             f"{r['avg_steps']:.0f}", str(r.get("bank_size") or "–")] for r in mine]
    return head, body


def comparison_table(comparisons: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """The paired comparisons as (header, body) cells."""
    def cell(c: dict[str, Any] | None, f: str = "+.3f") -> str:
        if c is None or c["difference"] is None:
            return "–"
        ci = c["ci95"]
        return (f"{c['difference']:{f}}" + (f" [{ci[0]:{f}}, {ci[1]:{f}}]" if ci else "") + f" {c['verdict']}")

    body = [[c["block"], c["method"], cell(c.get("vs_era0")), cell(c.get("vs_vpf")),
             cell(c.get("collision_steps_vs_vpf"), "+.1f"), cell(c.get("vs_planner")),
             cell(c.get("collision_steps_vs_planner"), "+.1f"),
             "–" if c["vpf_oracle_gap_closed"] is None else f"{c['vpf_oracle_gap_closed']:+.2f}"] for c in comparisons]
    return COMPARISON_HEADER, body


def format_ablation(rows: list[dict[str, Any]], comparisons: list[dict[str, Any]], cfg: AblationConfig) -> str:
    """``ablation.md``: the rows with their intervals, then the paired comparisons."""
    b = cfg.bench
    lines = ["# ERA ablation\n",
             f"{cfg.refine.episodes} refinement episodes per row (seed {cfg.refine.seed}); benchmark: "
             f"{b.episodes} episodes per block, {b.max_steps}-step limit, protocol seed {b.seed} (no training stage "
             "uses it); [lo, hi] = 95 % bootstrap interval over episodes.\n"]
    for row in cfg.rows:
        lines.append(f"- `{row}`: {VARIANTS[row].what}")
    for block in b.blocks:
        lines += [f"\n## {block}\n", *markdown_table(*ablation_table(rows, block))]
    lines += ["\n## Paired comparisons (same episodes)\n", *markdown_table(*comparison_table(comparisons))]
    if any(VARIANTS[row].era.get("verify") for row in cfg.rows):
        lines += ["\nunsafe proposals: share of verified decisions whose fused action, before the check, is predicted "
                  "to collide within the horizon; overrides: share where another candidate flew; searches: share "
                  "decided by the wide search; scored / decision: candidates forecast per decision."]
    return "\n".join(lines) + "\n"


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
        config = cfg.paper_dataset if source == "paper" else replace(cfg.dataset, teacher=source, forecast=cfg.forecast)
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

    rounds = dagger(start, [_data(out, cfg.given_data, cfg, progress)], v.retrain_rounds,
                    replace(cfg.dataset, forecast=cfg.forecast),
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
        episodes = refinement.refine(source, replace(cfg.refine, **{**v.levers, "forecast": cfg.forecast}), run,
                                     progress=progress)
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
    forecast = {"forecast": cfg.forecast}
    specs: list[tuple[str, str, dict[str, Any]]] = [(m, m, forecast if m == "planner" else {}) for m in cfg.references]
    seen: set[str] = set()
    runs: list[tuple[str, Variant, Path]] = []
    for row in cfg.rows:
        v = VARIANTS[row]
        for w in (v, *baselines(v)):
            src = _source(out, given, w, cfg, progress)
            if source_name(w, cfg) not in seen:
                seen.add(source_name(w, cfg))
                specs.append((era0_label(w, cfg), "era", {"checkpoint": str(src), **forecast}))
            if w is v and v.refined:
                runs.append((row, v, src))
    for row, v, src in runs:
        final = _refine(out, row, src, v, cfg, progress)
        specs.append((variant_label(row, cfg), "era", {"checkpoint": str(final), **forecast}))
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
