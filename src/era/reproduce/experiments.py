"""The experiments of ``era reproduce``, one function each: ``(layout, config, progress) -> summary``.

Each writes its files under ``OUT/experiments/NAME/`` and returns a small summary for the
stage marker; the report reads the files, never the summaries' numbers by hand.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable

from era.artifacts.io import write_json, write_text
from era.eval.perf.latency import measure_latency, write_latency
from era.eval.perf.scale import measure_scale, write_scale
from era.eval.protocol import EpisodeTask, MethodSpec, run_methods, run_record
from era.eval.report import format_table, read_results, write_results
from era.eval.robustness import run_robustness, write_robustness
from era.eval.validate import validate, write_validation
from era.parallel import parallel_map
from era.reproduce.ablation import ablate
from era.reproduce.config import ReproduceConfig
from era.reproduce.figures import plot_bank_scaling, plot_distances, plot_quality_boxes, plot_trajectories
from era.reproduce.layout import (
    FIGURES_FORMAT,
    Layout,
    improved_label,
    pct,
    refinement_checkpoints,
    selected_label,
    verified_label,
)
from era.retrieval.checkpoint import load
from era.train.refine.state import checkpoint_name

#: The five methods of the paper's Figs. 6–8, by row label.
MAIN_METHODS = ("era", "vpf", "bc", "ppo", "mpc")


#: The reproduction flies the forecast the paper's protocol was first measured on: the raw event list's, its
#: wide search only where every retrieved candidate is predicted to collide (the deployed ERA and planner fly
#: the world model: ``era bench``).
AS_FIRST_MEASURED = {"era": {"forecast": "cv"}, "era-nocws": {"forecast": "cv"},
                     "era-verified": {"forecast": "cv", "search_trigger": "contact"}, "planner": {"forecast": "cv"}}


def method_specs(lay: Layout, cfg: ReproduceConfig) -> list[MethodSpec]:
    """Every row of Table II: ERA at each checkpoint, the ablations, the baselines, the data fractions
    (forecast as :data:`AS_FIRST_MEASURED`)."""
    return [MethodSpec(s.label, s.name, {**s.options, **AS_FIRST_MEASURED.get(s.name, {})})
            for s in _method_specs(lay, cfg)]


def _method_specs(lay: Layout, cfg: ReproduceConfig) -> list[MethodSpec]:
    ab = checkpoint_name(cfg.ablation_episodes)
    specs = [MethodSpec(f"era@ep{ep}", "era", {"checkpoint": str(lay.main_run / checkpoint_name(ep))})
             for ep in refinement_checkpoints(cfg)]
    specs += [
        MethodSpec(improved_label(cfg), "era", {"checkpoint": str(lay.improved_run / ab)}),
        MethodSpec("era-norphys", "era", {"checkpoint": str(lay.norphys_run / ab)}),
        MethodSpec("era-nocws", "era-nocws", {"checkpoint": str(lay.main_run / ab)}),
        MethodSpec(verified_label(cfg), "era-verified", {"checkpoint": str(lay.main_run / ab)}),
        MethodSpec("vpf", "vpf"),
        MethodSpec("bc", "bc", {"model": str(lay.bc())}),
        MethodSpec("ppo", "ppo", {"model": str(lay.ppo)}),
        MethodSpec("mpc", "mpc"),
        MethodSpec("planner", "planner"),  # the oracle's search on the event list's forecast: deployable
        MethodSpec("oracle", "oracle"),  # the privileged ceiling, never deployable
    ]
    for f in cfg.fractions:
        specs += [MethodSpec(f"era-{pct(f)}", "era", {"checkpoint": str(lay.fraction_run(f) / ab)}),
                  MethodSpec(f"bc-{pct(f)}", "bc", {"model": str(lay.bc(f))})]
    return specs


def main_specs(lay: Layout, cfg: ReproduceConfig) -> list[MethodSpec]:
    """The five methods of Figs. 6–8, labelled as in the table (ERA at the deployed checkpoint)."""
    by_label = {s.label: s for s in method_specs(lay, cfg)}
    return [by_label[selected_label(cfg)] if m == "era" else by_label[m] for m in MAIN_METHODS]


def load_table2(lay: Layout) -> dict[str, Any]:
    return read_results(lay.experiments / "table2" / "results.json")


# -- Table II / III -----------------------------------------------------------------------------------

def table2(lay: Layout, cfg: ReproduceConfig, progress: bool) -> dict[str, Any]:
    """Every method on both blocks under the benchmark protocol (Table III is the same run's
    goal-reached-only columns)."""
    result = run_methods(method_specs(lay, cfg), cfg.bench, progress=progress)
    out = lay.experiments / "table2"
    write_results(result, out, {"profile": cfg.profile, "episodes": cfg.bench.episodes})
    write_text(out / "table.txt", format_table(result.rows))
    return {"rows": len(result.rows), "episodes": len(result.episodes)}


def table2_powered(lay: Layout, cfg: ReproduceConfig, progress: bool) -> dict[str, Any]:
    """Table II's methods on the powered protocol (``cfg.powered``), which decides the findings."""
    if cfg.powered is None:
        return {"skipped": "this profile has no powered protocol"}
    result = run_methods(method_specs(lay, cfg), cfg.powered, progress=progress)
    out = lay.experiments / "powered"
    write_results(result, out, {"profile": cfg.profile, "episodes": cfg.powered.episodes, "seed": cfg.powered.seed})
    write_text(out / "table.txt", format_table(result.rows))
    return {"rows": len(result.rows), "episodes": len(result.episodes)}


def load_powered(lay: Layout) -> dict[str, Any] | None:
    path = lay.experiments / "powered" / "results.json"
    return read_results(path) if path.is_file() else None


# -- Fig. 3 -----------------------------------------------------------------------------------------

def fig3(lay: Layout, cfg: ReproduceConfig, progress: bool) -> dict[str, Any]:
    """Latent-model validation on a held-out extreme episode, for ERA-0 and the deployed checkpoint."""
    out: dict[str, Any] = {}
    for ep in sorted({0, cfg.ablation_episodes}):
        path = lay.main_run / checkpoint_name(ep)
        v = validate(load(path), "extreme", max_steps=cfg.validation_max_steps)
        write_validation(v, lay.experiments / "fig3" / checkpoint_name(ep), {"checkpoint": str(path)})
        out[checkpoint_name(ep)] = v.summary()
    return out


# -- Fig. 4 -----------------------------------------------------------------------------------------

def fig4(lay: Layout, cfg: ReproduceConfig, progress: bool) -> dict[str, Any]:
    """Success rate, average steps and reaction time against bank size (from Table II's ERA rows)."""
    rows = [r for r in load_table2(lay)["rows"] if r["method"].startswith("era@ep")]
    plot_bank_scaling(rows, lay.experiments / "fig4" / "fig4.png")
    return {"checkpoints": len({r["method"] for r in rows})}


# -- Figs. 5–8 --------------------------------------------------------------------------------------

def _common_reached(episodes: list[dict[str, Any]], labels: list[str], block: str, n: int) -> int:
    """The first episode index that every method in ``labels`` completed (0 if none)."""
    reached = {(e["method"], e["index"]) for e in episodes if e["block"] == block and e["reached"]}
    for i in range(n):
        if all((m, i) in reached for m in labels):
            return i
    return 0


def _records(specs: list[MethodSpec], cfg: ReproduceConfig, block: str, index: int, progress: bool) -> dict[str, Any]:
    tasks = [EpisodeTask(s.name, block, index, cfg.bench, s.options) for s in specs]
    out = parallel_map(run_record, tasks, cfg.bench.workers, desc=f"{block} episode {index}", progress=progress)
    return {s.label: rec for s, (rec, _) in zip(specs, out)}


def figures(lay: Layout, cfg: ReproduceConfig, progress: bool) -> dict[str, Any]:
    """Fig. 5 (ablation trajectories + quality box plots), Fig. 6 (distance to intruders),
    Fig. 7 (3D trajectories) and Fig. 8 (quality box plots across methods)."""
    table = load_table2(lay)
    eps, n = table["episodes"], cfg.bench.episodes
    by_label = {s.label: s for s in method_specs(lay, cfg)}
    out = lay.experiments / "figures"
    sel = selected_label(cfg)

    ablation = [sel, "era-norphys", "era-nocws"]
    i5 = _common_reached(eps, ablation, "extreme", n)
    rec5 = _records([by_label[m] for m in ablation], cfg, "extreme", i5, progress)
    plot_trajectories(rec5, out / "fig5_ablation_trajectories.png",
                      f"Ablation, extreme episode {i5}: ERA / w/o R_phys / w/o CWS")
    plot_quality_boxes(eps, ablation, "extreme", out / "fig5_ablation_quality.png")

    main = [s.label for s in main_specs(lay, cfg)]
    i6 = _common_reached(eps, main, "medium", n)
    rec6 = _records(main_specs(lay, cfg), cfg, "medium", i6, progress)
    plot_distances(rec6, out / "fig6_distances.png", f"medium episode {i6}", cfg.bench.world)
    plot_trajectories(rec6, out / "fig7_trajectories.png", f"medium episode {i6}: all methods")
    plot_quality_boxes(eps, main, "extreme", out / "fig8_quality.png")
    same = bool((rec5[sel].positions.shape == rec5["era-norphys"].positions.shape)
                and (rec5[sel].positions == rec5["era-norphys"].positions).all())
    write_json(lay.figures_record, {"format": FIGURES_FORMAT, "version": 1, "fig5_episode": i5, "fig6_episode": i6,
                                      "fig5_norphys_identical_path": same,
                                      "fig6_min_clearance": {k: float(r.min_surface.min()) if len(r.min_surface) else None
                                                             for k, r in rec6.items()},
                                      "reached": {**{f"fig5/{k}": r.reached for k, r in rec5.items()},
                                                  **{f"fig6/{k}": r.reached for k, r in rec6.items()}}})
    return {"fig5_episode": i5, "fig6_episode": i6, "fig5_norphys_identical_path": same}


# -- Tables IV and V --------------------------------------------------------------------------------

def table4(lay: Layout, cfg: ReproduceConfig, progress: bool) -> dict[str, Any]:
    """The latency breakdown of the deployed checkpoint (its own ``auto`` index), as ``era latency``."""
    path = lay.main_run / checkpoint_name(cfg.ablation_episodes)
    report = measure_latency(load(path), cfg.latency_batches, 1, cfg.latency_precisions,
                             batch_threads=None, warmup=cfg.latency_warmup, iters=cfg.latency_iterations)
    report["checkpoint"] = str(path)
    write_latency(report, lay.experiments / "table4")
    e2e = report["results"]["float32/batch1"]["end_to_end"]
    return {"end_to_end_mean_ms": e2e["mean_ms"], "speedup_over_mpc": report.get("era_speedup_over_mpc")}


def table5(lay: Layout, cfg: ReproduceConfig, progress: bool) -> dict[str, Any]:
    """Bank size against memory, retrieval latency and recall, as ``era scale``."""
    paths = [lay.main_run / checkpoint_name(ep) for ep in refinement_checkpoints(cfg)]
    rows = measure_scale([(p.name, load(p).bank) for p in paths], cfg.scale_sizes, cfg.scale_backends,
                         progress=progress)
    write_scale(rows, paths, lay.experiments / "table5", figure="fig9_scale.png")
    return {"rows": len(rows)}


def robustness(lay: Layout, cfg: ReproduceConfig, progress: bool) -> dict[str, Any]:
    """The limitations as benchmark blocks, as ``era robustness``: the five main methods (the paper's
    ERA among them), the verified ERA, ERA without CWS, the planner (every row's paired reference) and
    the oracle, on the fork blocks and the blocks whose intruders manoeuvre, pursue or gust, under
    imperfect perception and quadrotor dynamics."""
    if cfg.robustness is None:
        return {"skipped": f"profile {cfg.profile} has no robustness experiment"}
    by_label = {s.label: s for s in method_specs(lay, cfg)}
    specs = main_specs(lay, cfg) + [by_label[verified_label(cfg)], by_label["era-nocws"], by_label["planner"],
                                    by_label["oracle"]]
    rob = replace(cfg.robustness, workers=cfg.bench.workers)
    data = run_robustness(specs, rob, progress=progress, checkpoint=specs[0].options["checkpoint"])
    write_robustness(data, lay.experiments / "robustness")
    return {"rows": len(data["rows"])}


def ablation(lay: Layout, cfg: ReproduceConfig, progress: bool) -> dict[str, Any]:
    """The ablation (``era ablate``, every row of the profile's config) from this run's ERA-0 (the paper row's)."""
    if cfg.ablation is None:
        return {"skipped": f"profile {cfg.profile} has no ablation experiment"}
    ab = replace(cfg.ablation, bench=replace(cfg.ablation.bench, workers=cfg.bench.workers))
    result = ablate(lay.era0, ab, lay.experiments / "ablation", progress=progress)
    return {"rows": len(result.rows), "comparisons": len(result.comparisons)}


EXPERIMENT_FUNCS: dict[str, Callable[[Layout, ReproduceConfig, bool], dict[str, Any]]] = {
    "table2": table2, "powered": table2_powered, "fig3": fig3, "fig4": fig4, "figures": figures, "table4": table4,
    "table5": table5,
    "robustness": robustness, "ablation": ablation,
}
