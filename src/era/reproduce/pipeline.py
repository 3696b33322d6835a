"""``era reproduce``: the paper's whole experimental section (§III) as cached stages.

Order: expert data → pretraining (all data, and the 25 % / 50 % subsets) → refinement (the
main run with checkpoints every ``save_every`` episodes, our improved refinement
beside it for ``ablation_episodes`` episodes (rows ``era+@epN``), the "w/o R_phys" run and the
subset runs) → baselines (BC 100/50/25 %, PPO; the MPC solver is built once) → experiments (Table II /
III, Fig. 3 validation, Fig. 4 bank scaling, Figs. 5–8 episode figures, Table IV latency,
Table V / Fig. 9 scalability, the robustness blocks, the ablation of the refinement and verification levers) →
``report.md`` / ``report.html``.

Episodes and training runs are tasks handed to :func:`era.parallel.parallel_map`, so the same
run goes to a local process pool or, inside :func:`era.parallel.use_backend`, to Ray.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from era.errors import InputError
from era.parallel import current_backend, parallel_map, use_backend
from era.reproduce.config import ReproduceConfig
from era.reproduce.layout import Layout, pct
from era.reproduce.stages import StageStore
from era.train.refine.config import IMPROVED_REFINEMENT

#: Experiments, in the order they run; each is reachable alone with ``--only``.
EXPERIMENTS = ("table2", "powered", "fig3", "fig4", "figures", "table4", "table5", "robustness", "ablation")
#: Experiments that read another's results.
AFTER = {"fig4": ("table2",), "figures": ("table2",)}
#: What each experiment needs trained first.
NEEDS = {
    "table2": ("main", "ablations", "fractions", "baselines"),
    "powered": ("main", "ablations", "fractions", "baselines"),
    "fig3": ("main",),
    "fig4": ("main",),
    "figures": ("main", "ablations", "baselines"),
    "table4": ("main",),
    "table5": ("main",),
    "robustness": ("main", "ablations", "baselines"),
    "ablation": (),  # ERA-0 only: era ablate refines and benchmarks its own rows
}


# -- training tasks (module level: they travel to worker processes or Ray) ------------------------

@dataclass(frozen=True)
class TrainTask:
    """One training run: ``kind`` in pretrain / refine / bc / ppo, with what it needs."""

    kind: str
    out: str
    cfg: ReproduceConfig
    source: str = ""
    fraction: float = 1.0
    rphys: bool = True
    episodes: int = 0
    mode: str = "paper"
    """Refinement: ``paper`` (``cfg.refine`` as it is) or ``improved`` (``IMPROVED_REFINEMENT`` on top)."""


#: Training kinds that go on from their own half-written output folder (refinement from its checkpoints, PPO
#: from its resume state); the others' folders are cleared before they run again.
RESUMING_KINDS = ("refine", "ppo")


#: BLAS threads of every training run, wherever it runs: float results depend on the count, so it
#: is fixed (in-process, pool workers and Ray workers would otherwise each pick their own).
TRAINING_BLAS_THREADS = 2


def run_training(task: TrainTask) -> dict[str, Any]:
    """Run one training task into ``task.out``; a summary for the stage marker."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(TRAINING_BLAS_THREADS, user_api="blas"):
        return _run_training(task)


def _run_training(task: TrainTask) -> dict[str, Any]:
    from era.train import dataset

    cfg, out = task.cfg, Path(task.out)
    if task.kind == "pretrain":
        from era.train.build import build_and_save

        ckpt, result = build_and_save(task.source, out, cfg.pretrain, progress=False, fraction=task.fraction)
        return {"bank_size": len(ckpt.bank), "heldout_metric": result.report["final"]["heldout_metric"],
                "heldout_imitation": result.report["final"]["heldout_imitation"],
                "pearson": result.report["heldout_latent_dphys_pearson"]}
    if task.kind == "refine":
        from era.train.refine.run import refine

        rcfg = replace(cfg.refine, episodes=task.episodes or cfg.refine.episodes, use_rphys=task.rphys,
                       save_every=min(cfg.refine.save_every, task.episodes or cfg.refine.episodes))
        if task.mode == "improved":
            rcfg = replace(rcfg, **{**IMPROVED_REFINEMENT, "forecast": "cv"})  # the reproduction flies the raw list
        episodes = refine(task.source, rcfg, out, progress=False)
        return {"episodes": len(episodes), "bank_size": episodes[-1]["bank_size"] if episodes else None}
    if task.kind == "bc":
        from era.train.bc import save_bc, train_bc

        policy, history = train_bc(dataset.load(task.source), replace(cfg.bc, fraction=task.fraction), progress=False)
        save_bc(policy, history, out)
        return {"pairs": policy.meta["pairs"], "heldout_loss": history[-1]["heldout_loss"]}
    if task.kind == "ppo":
        from era.train.ppo import train_ppo

        result = train_ppo(cfg.ppo, out, progress=False)
        return {"timesteps": cfg.ppo.timesteps, **{k: v for k, v in result.items() if isinstance(v, (int, float, str))}}
    raise InputError(f"training task kind: {task.kind!r}")


def _safe_training(task: TrainTask) -> dict[str, Any]:
    """:func:`run_training` that reports a failure instead of raising, so the runs that finished
    beside it are still recorded; with its own wall time."""
    tic = time.perf_counter()
    try:
        return {"ok": True, "result": run_training(task), "wall_s": time.perf_counter() - tic}
    except Exception as e:  # noqa: BLE001 - reported with the stage named by the caller
        return {"ok": False, "error": f"{type(e).__name__}: {e}", "wall_s": time.perf_counter() - tic}


def _train_group(store: StageStore, group: list[tuple[str, TrainTask]], progress: bool,
                 needs: dict[str, tuple[str, ...]] | None = None) -> None:
    """Run the unfinished runs of ``group`` as parallel tasks: in a local pool of fresh processes,
    one per core, or on Ray. ``needs[name]`` names runs of the group that must finish before
    ``name`` starts (it reads their models); the others are independent. Each run sets its own
    thread counts, so where it runs does not change what it computes."""
    needs = needs or {}
    todo = [(name, t) for name, t in group if not store.done(name)]
    store.skipped += [name for name, _ in group if store.done(name)]
    for _, t in todo:
        if t.kind not in RESUMING_KINDS:  # the others start clean
            shutil.rmtree(t.out, ignore_errors=True)
    if not todo:
        return
    if len(todo) == 1 and current_backend() == "local":
        name, t = todo[0]
        store.run(name, lambda: run_training(t))
        return
    print(f"[reproduce] training in parallel: {', '.join(n for n, _ in todo)}", flush=True)
    position = {name: i for i, (name, _) in enumerate(todo)}
    after = [tuple(position[n] for n in needs.get(name, ()) if n in position) for name, _ in todo]
    failed = []

    def record(i: int, outcome: dict[str, Any]) -> None:  # as each run ends, so a kill keeps the finished ones
        name = todo[i][0]
        if outcome["ok"]:
            store.run(name, lambda: outcome["result"], wall_s=outcome["wall_s"])
        else:
            failed.append((name, outcome["error"]))

    parallel_map(_safe_training, [t for _, t in todo], progress=progress, single_threaded=False,
                 desc="training runs", start_method="spawn", on_done=record, after=after)
    if failed:  # the finished runs above are recorded; name the first that failed
        name, error = failed[0]
        store.run(name, lambda: _fail(error))


def _fail(error: str) -> dict[str, Any]:
    raise RuntimeError(error)


# -- the run ------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ReproduceResult:
    out: Path
    ran: list[str]
    skipped: list[str]
    report: Path | None
    wall_s: float


def reproduce(cfg: ReproduceConfig, out: str | os.PathLike, backend: str = "local", address: str | None = None,
              only: tuple[str, ...] | None = None, progress: bool = True, report_only: bool = False) -> ReproduceResult:
    """Run (or resume) the reproduction into ``out``; see the module docstring. ``report_only``
    runs nothing and writes the report of what has finished (see :func:`partial_report`)."""
    for name in only or ():
        if name not in EXPERIMENTS:
            raise InputError(f"--only: unknown experiment {name!r}; expected some of {', '.join(EXPERIMENTS)}")
    if report_only:
        if only:
            raise InputError("--report-only runs nothing, so --only has nothing to select; give one of them")
        return partial_report(cfg, out)
    tic = time.perf_counter()
    wanted = [e for e in EXPERIMENTS if e in (only or EXPERIMENTS) or
              any(e in AFTER.get(o, ()) for o in (only or ()))]
    needs = {n for e in wanted for n in NEEDS[e]}
    lay = Layout(Path(out))
    with StageStore.open(out, cfg) as store, use_backend(backend, address):  # the folder is this process's till the end
        _prepare(store, lay, cfg, needs, progress)
        from era.reproduce import experiments  # here, not at the top: `era --help` stays light (no SciPy)

        for name in wanted:
            store.run(name, lambda name=name: experiments.EXPERIMENT_FUNCS[name](lay, cfg, progress))
        report = None
        if not only:
            from era.reproduce.report import write_report

            report = write_report(lay, cfg, spans=store.timings())
    return ReproduceResult(Path(out), store.ran, store.skipped, report, time.perf_counter() - tic)


def partial_report(cfg: ReproduceConfig, out: str | os.PathLike) -> ReproduceResult:
    """The report of a run that has not finished (a multi-hour profile, or one that was stopped):
    every finished experiment's section, a line for each unfinished one. Runs no stage; the run's
    Table II must be done (it is what the report is built on). It takes no lock, so that it works
    beside the process running the stages (the report's files are written atomically)."""
    tic = time.perf_counter()
    if not (Path(out) / "manifest.json").is_file():
        raise InputError(f"--report-only: {out} holds no era reproduce run")
    store = StageStore.view(out, cfg)
    if not store.done("table2"):
        raise InputError(f"--report-only: {out} has not finished Table II yet, and the report is built on it; "
                         "re-run without --report-only to go on")
    from era.reproduce.report import write_report

    unfinished = tuple(e for e in EXPERIMENTS if not store.done(e))
    report = write_report(Layout(Path(out)), cfg, spans=store.timings(), unfinished=unfinished)
    return ReproduceResult(Path(out), [], [], report, time.perf_counter() - tic)


def _prepare(store: StageStore, lay: Layout, cfg: ReproduceConfig, needs: set[str], progress: bool) -> None:
    from era.train import dataset

    def make_data() -> dict[str, Any]:
        ds = dataset.generate(cfg.dataset, workers=cfg.bench.workers, progress=progress)
        dataset.save(ds, lay.data)
        return {"pairs": len(ds), "engaged_pairs": int((ds.counts > 0).sum()),
                "episodes_kept": int(ds.episode_kept.sum()), "episodes": int(len(ds.episode_kept))}

    store.run("data", make_data)
    data = str(lay.data)
    _train_group(store, [("pretrain", TrainTask("pretrain", str(lay.era0), cfg, data))], progress)
    era0 = str(lay.era0)
    group: list[tuple[str, TrainTask]] = []
    if "main" in needs:
        group.append(("refine", TrainTask("refine", str(lay.main_run), cfg, era0)))
        group.append(("refine-improved", TrainTask("refine", str(lay.improved_run), cfg, era0, mode="improved",
                                                   episodes=cfg.ablation_episodes)))
    if "baselines" in needs:  # the two longest runs first, so that they overlap
        group.append(("ppo", TrainTask("ppo", str(lay.ppo), cfg)))
    if "ablations" in needs:
        group.append(("refine-norphys", TrainTask("refine", str(lay.norphys_run), cfg, era0, rphys=False,
                                                  episodes=cfg.ablation_episodes)))
    if "fractions" in needs:
        group += [(f"pretrain-{pct(f)}", TrainTask("pretrain", str(lay.era0_fraction(f)), cfg, data, fraction=f))
                  for f in cfg.fractions]
    if "baselines" in needs or "fractions" in needs:
        fr = (1.0, *cfg.fractions) if "fractions" in needs else (1.0,)
        group += [(lay.bc(f).name, TrainTask("bc", str(lay.bc(f)), cfg, data, fraction=f)) for f in fr]
    after: dict[str, tuple[str, ...]] = {}
    if "fractions" in needs:  # refining a subset model starts once it is pretrained
        for f in cfg.fractions:
            group.append((f"refine-{pct(f)}", TrainTask("refine", str(lay.fraction_run(f)), cfg,
                                                        str(lay.era0_fraction(f)), episodes=cfg.ablation_episodes)))
            after[f"refine-{pct(f)}"] = (f"pretrain-{pct(f)}",)
    _train_group(store, group, progress, after)
    if "baselines" in needs:
        store.run("mpc-solver", _build_mpc)


def _build_mpc() -> dict[str, Any]:
    """Build (or find in the cache) the acados solver once, so no benchmark episode times a build."""
    from era.controllers.mpc import AcadosUnavailable, MPCController

    tic = time.perf_counter()
    try:
        MPCController()
    except AcadosUnavailable as e:
        return {"available": False, "reason": str(e)}
    return {"available": True, "build_s": time.perf_counter() - tic}
