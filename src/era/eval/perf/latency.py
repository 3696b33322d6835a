"""``era latency`` (the paper's Table IV): the deployed decision's latency, stage by stage.

One definition of a decision's latency: ``ERAController.act`` on one observation batch, what a
user's control loop pays (validation of the observation, then :func:`era.retrieval.decide.decide`); the
benchmark's reaction time times the same call. Protocol: 30 warm-up calls, then 200 timed calls
cycling through 64 consecutive mid-flight scenes (:func:`flight_scenes`: steps 100–163 of an extreme
flight, event lists as long as in the benchmark's flights, each trimmed to its own events as a flying
controller sees it); mean, p50, p95, p99 in ms.

``end_to_end`` is ``act()`` as deployed, uninstrumented. The stages are measured *inside the
same kind of calls*: a second run of ``act()`` with the stage functions of :mod:`era.retrieval.decide`
wrapped by timers (validation; encoder; knowledge bank: search + weights; stabilizer: ΔV +
accept; action fusion: CWS + mean; confidence: the coverage confidence and its fallback, where
the checkpoint has one; where the decision's compiled pass flies, :mod:`era.retrieval.compiled`, these are
one stage, ``retrieval``), and ``glue`` is that call's time outside those stages (decide's joins,
the nominal command, the controller's counters). The stages sum to the instrumented call, which
is reported beside ``end_to_end`` (the timers' own cost is their difference).
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from era import machine
from era.artifacts.io import read_json, write_json, write_text
from era.artifacts.tables import text_table
from era.controllers import base as controller_base
from era.controllers.era import ERAController
from era.controllers.mpc import AcadosUnavailable, MPCController
from era.controllers.mppi import MPPIController
from era.controllers.planner import PlannerController
from era.controllers.vpf import VPFController
from era.errors import InputError
from era.eval.config import (
    LATENCY_BATCHES,
    LATENCY_ITERATIONS,
    LATENCY_MPPI_BATCH_ITERATIONS,
    LATENCY_MPPI_BATCH_WARMUP,
    LATENCY_WARMUP,
)
from era.eval.perf.scale import queries_from
from era.eval.perf.timing import call_times, summary_ms, timings
from era.forecast.config import WorldModelConfig
from era.retrieval import confidence
from era.retrieval import decide as policy
from era.retrieval.checkpoint import Checkpoint
from era.world.events import Observation

WARMUP, ITERS, SCENES = LATENCY_WARMUP, LATENCY_ITERATIONS, 64
FORMAT, VERSION = "era-latency", 2  # 2: act() end to end, stages inside it, no float16


#: Table IV's stages: the functions each one times, as (module, name): the controller's one validation
#: of its input, then the stages of :mod:`era.retrieval.decide` (``confidence``: every function the
#: decision takes from :mod:`era.retrieval.confidence`).
STAGES = {"validation": ((controller_base, "validate"),), "encoder": ((policy, "stage_encode"),),
          "knowledge_bank": ((policy, "stage_retrieve"),), "stabilizer": ((policy, "stage_filter"),),
          "action_fusion": ((policy, "fuse"),), "confidence": (), "verification": ((policy, "verify"),),
          "retrieval": ((policy, "stage_compiled"),)}  # the compiled pass: encoder to confidence in one call


@contextlib.contextmanager
def stage_timers(acc: dict[str, float]) -> Iterator[None]:
    """Wrap the functions of :data:`STAGES` so each call adds its time to ``acc[stage]`` (seconds);
    restored on exit."""
    names = {fn: stage for stage, fns in STAGES.items() for fn in fns}
    names.update({(policy, n): "confidence" for n, f in vars(policy).items()
                  if callable(f) and getattr(f, "__module__", None) == confidence.__name__})
    saved = {(module, n): getattr(module, n) for module, n in names}

    def timed(fn: Callable, stage: str) -> Callable:
        def wrapper(*args, **kwargs):
            tic = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                acc[stage] += time.perf_counter() - tic
        return wrapper

    try:
        for (module, n), stage in names.items():
            setattr(module, n, timed(saved[module, n], stage))
        yield
    finally:
        for (module, n), f in saved.items():
            setattr(module, n, f)


def cycling(scenes: Observation | list[Observation]) -> Callable[[], Observation]:
    """A function returning the next of ``scenes`` on each call (round robin)."""
    scenes = scenes if isinstance(scenes, list) else [scenes]
    state = {"i": -1}

    def next_scene() -> Observation:
        state["i"] = (state["i"] + 1) % len(scenes)
        return scenes[state["i"]]
    return next_scene


def act_table(ckpt: Checkpoint, scenes: Observation | list[Observation], warmup: int = WARMUP, iters: int = ITERS
              ) -> dict[str, dict[str, float]]:
    """``ERAController.act`` on ``scenes`` in turn: uninstrumented (``end_to_end``), then with stage
    timers (each stage, ``glue`` = the rest of the same call, ``instrumented_total``)."""
    scene = cycling(scenes)
    controller = ERAController(ckpt)
    controller.reset(0, scene().batch_size)
    out = {"end_to_end": timings(lambda: controller.act(scene()), warmup, iters)}
    acc = dict.fromkeys(STAGES, 0.0)
    per = {stage: np.empty(iters) for stage in (*STAGES, "glue", "instrumented_total")}
    with stage_timers(acc):
        for i in range(warmup + iters):
            for stage in acc:
                acc[stage] = 0.0
            obs = scene()
            tic = time.perf_counter()
            controller.act(obs)
            total = time.perf_counter() - tic
            if i >= warmup:
                j = i - warmup
                for stage, v in acc.items():
                    per[stage][j] = v
                per["glue"][j] = total - sum(acc.values())
                per["instrumented_total"][j] = total
    out.update({stage: summary_ms(t) for stage, t in per.items() if stage in ("validation", "glue") or t.any()})
    return {k: out[k] for k in (*STAGES, "glue", "instrumented_total", "end_to_end") if k in out}


#: The flight step ``era latency``'s scenes start at: mid-flight, where an event list is as long as in the
#: benchmark's flights (10.6 events on average in extreme, against 3.5 in the first engaged step).
FLIGHT_START = 100


def flight_scenes(batch: int, scenes: int = SCENES, seed: int = 0, block: str = "extreme",
                  start: int = FLIGHT_START) -> list[Observation]:
    """``scenes`` consecutive observation batches of ``batch`` benchmark flights of ``block`` (the VPF
    teacher flying them to the protocol's goals) from step ``start`` on, each trimmed to its own longest
    list (as the world hands a flying controller its batch): event lists as long as in flight, and in
    flight order, so a world model's tracks live as they do in flight."""
    from era.eval.config import BenchConfig
    from era.eval.protocol import sample_goal
    from era.world.events import observe
    from era.world.sim import World
    from era.world.spawners.registry import make_spawner

    cfg = BenchConfig()
    world = World(cfg.world, batch, make_spawner(block))
    world.reset(np.random.default_rng(seed), goal=np.stack([sample_goal(cfg, block, j) for j in range(batch)]))
    pilot = VPFController()
    pilot.reset(seed, batch)
    out = []
    for t in range(start + scenes):
        obs = observe(world.state, cfg.events)
        if t >= start:
            out.append(_trimmed(obs))
        world.step(pilot.act(obs))
    return out


def _trimmed(obs: Observation) -> Observation:
    """``obs`` with its events moved to the front of each row and cut to the longest row (at least one slot)."""
    mask = obs.mask
    order = np.argsort(~mask, axis=1, kind="stable")[:, : max(int(mask.sum(axis=1).max()), 1)]
    take = lambda a: np.take_along_axis(a, order if a.ndim == 2 else order[..., None], axis=1)  # noqa: E731
    return Observation(take(obs.events), take(mask), obs.ego_velocity, obs.goal_delta)


#: The blocks whose mid-flight scenes ``era latency`` splits the deployed ERA's calls on, by whether its check
#: ran the wide search (it runs on most extreme decisions, on about a tenth of medium ones).
SEARCH_SPLIT_BLOCKS = ("medium", "extreme")

#: Precisions ``era latency`` measures: ``float32`` is the checkpoint as deployed.
PRECISIONS = ("float32",)


def deployed(ckpt: Checkpoint, precision: str) -> Checkpoint:
    """The checkpoint in one of :data:`PRECISIONS`."""
    if precision not in PRECISIONS:
        raise InputError(f"precision: expected one of {PRECISIONS}, got {precision!r}")
    return ckpt


def thread_info() -> dict[str, Any]:
    """The cores, BLAS pools and FAISS OpenMP threads this measurement ran with."""
    import faiss
    from threadpoolctl import threadpool_info

    return {"cpu_count": os.cpu_count(), "blas": [{"api": i.get("internal_api"), "threads": i.get("num_threads")}
                                                   for i in threadpool_info()],
            "faiss_omp_threads": faiss.omp_get_max_threads()}


def footprint(ckpt: Checkpoint) -> dict[str, float]:
    """The checkpoint's parameter and bank payload sizes (MB) and its bank size."""
    params = sum(a.nbytes for a in ckpt.encoder.as_dict().values()) + ckpt.dynamics.psi.nbytes + ckpt.dynamics.gamma.nbytes
    return {"parameters_mb": params / 1e6, "bank_payload_mb": ckpt.bank.payload_bytes / 1e6,
            "bank_size": len(ckpt.bank)}


def measure_latency(ckpt: Checkpoint, batches: tuple[int, ...] = LATENCY_BATCHES, threads: int = 1,
                    precisions: tuple[str, ...] = ("float32",), compare_mpc: bool = True,
                    batch_threads: int | None = None, warmup: int = WARMUP, iters: int = ITERS,
                    progress: bool = False) -> dict[str, Any]:
    """Table IV for ``ckpt`` on this machine: batch 1 on ``threads`` threads, larger batches on
    ``batch_threads`` (default: the same)."""
    import faiss
    from threadpoolctl import threadpool_limits
    from tqdm import tqdm

    batch_threads = batch_threads or threads
    out: dict[str, Any] = {"format": FORMAT, "version": VERSION, "footprint": footprint(ckpt),
                           "backend": ckpt.bank.backend, "threads": threads,
                           "batch_threads": batch_threads, "warmup": warmup, "iterations": iters, "results": {},
                           "thread_info": {}, "load_average": list(os.getloadavg()),
                           "recall_at_5": index_recall(ckpt), "machine": machine.dispatch()}
    models = {name: deployed(ckpt, name) for name in precisions}
    bar = tqdm(total=len(batches) * len(models) + int(compare_mpc), desc="latency", unit="table",
               disable=not progress, dynamic_ncols=True)
    for b in batches:
        # retrieval (FAISS, OpenMP) gets the threads; the small matrix products stay on one BLAS
        # thread, whose idle spinning would otherwise compete with FAISS for the same cores
        n_threads = threads if b == 1 else batch_threads
        with threadpool_limits(threads, user_api="blas"):
            faiss.omp_set_num_threads(n_threads)
            out["thread_info"][f"batch{b}"] = thread_info()
            scenes = flight_scenes(b, SCENES if b == 1 else 4)
            for name, model in models.items():
                out["results"][f"{name}/batch{b}"] = act_table(model, scenes, warmup, iters)
                bar.update()
            # on the same scenes: ERA without its check (what verification costs), and the planner
            first = next(iter(models.values()))
            if first.era.verify:
                out.setdefault("unverified", {})[f"batch{b}"] = act_timings(ERAController(first, verify=False), scenes,
                                                                            warmup, iters)
            out.setdefault("planner", {})[f"batch{b}"] = act_timings(PlannerController(), scenes, warmup, iters)
            # the same decisions on the world model's belief (scenes in turn: every track starts, coasts, is dropped)
            out.setdefault("planner_tracked", {})[f"batch{b}"] = act_timings(
                PlannerController(world_model=WorldModelConfig()), scenes, warmup, iters)
            out.setdefault("era_tracked", {})[f"batch{b}"] = act_timings(
                ERAController(first, verify=True, world_model=WorldModelConfig()), scenes, warmup,
                iters)
            if b == 1:  # its calls split by whether the check ran the wide search, beside the planner, per block
                out["era_tracked_by_search"] = {}
                for block in SEARCH_SPLIT_BLOCKS:
                    same = block == "extreme"  # the scenes above: the planner on them is timed already
                    on = scenes if same else flight_scenes(1, SCENES, block=block)
                    planner = out["planner_tracked"]["batch1"] if same else act_timings(
                        PlannerController(world_model=WorldModelConfig()), on, warmup, iters)
                    out["era_tracked_by_search"][block] = {
                        **by_search(ERAController(first, verify=True, world_model=WorldModelConfig()), on, warmup,
                                    iters), "planner": planner}
            out.setdefault("vpf", {})[f"batch{b}"] = act_timings(VPFController(), scenes, warmup, iters)
            # MPPI on the planner's world model and cost (batched: every row in one pytorch-mppi call), on fewer
            # calls above batch 1 (LATENCY_MPPI_BATCH_ITERATIONS)
            calls = (warmup, iters) if b == 1 else (min(warmup, LATENCY_MPPI_BATCH_WARMUP),
                                                    min(iters, LATENCY_MPPI_BATCH_ITERATIONS))
            out.setdefault("mppi", {})[f"batch{b}"] = {
                **act_timings(MPPIController(world_model=WorldModelConfig()), scenes, *calls), "iterations": calls[1]}
        e2e = out["results"][f"float32/batch{b}"]["end_to_end"]
        out.setdefault("decisions_per_s", {})[f"batch{b}"] = b / (e2e["mean_ms"] / 1e3)
    faiss.omp_set_num_threads(threads)
    if compare_mpc:
        with threadpool_limits(threads, user_api="blas"):
            out["mpc_batch1"] = mpc_latency(flight_scenes(1), warmup, iters)
        bar.update()
        if out["mpc_batch1"] is not None and "float32/batch1" in out["results"]:
            out["era_speedup_over_mpc"] = out["mpc_batch1"]["mean_ms"] / \
                out["results"]["float32/batch1"]["end_to_end"]["mean_ms"]
    bar.close()
    out["load_average_after"] = list(os.getloadavg())
    return out


def index_recall(ckpt: Checkpoint) -> float:
    """recall@5 of the checkpoint's index against exact search (1.0 for exact search) on the
    queries ``era scale`` uses: 256 bank latents with a small jitter."""
    if ckpt.bank.backend == "exact" or len(ckpt.bank) < 5:
        return 1.0
    return float(ckpt.bank.recall(queries_from(ckpt.bank), 5))


def act_timings(controller, scenes: Observation | list[Observation], warmup: int = WARMUP, iters: int = ITERS
                ) -> dict[str, float]:
    """A controller's ``act`` on ``scenes`` in turn, end to end."""
    scene = cycling(scenes)
    controller.reset(0, scene().batch_size)
    return timings(lambda: controller.act(scene()), warmup, iters)


def by_search(controller: ERAController, scenes: Observation | list[Observation], warmup: int = WARMUP,
              iters: int = ITERS) -> dict[str, Any]:
    """A verified ERA's ``act`` on ``scenes`` in turn (batch 1), its calls split by whether its check ran the
    wide search: ``{"searched": share, "no_search": timings, "search": timings}`` (a side that no call took:
    None). Where retrieval is cheaper than planning is the ``no_search`` side."""
    scene = cycling(scenes)
    controller.reset(0, scene().batch_size)
    ran = np.zeros(iters, bool)

    def call(i: int) -> None:
        controller.act(scene())
        ver = controller.last_decision.verification if controller.last_decision is not None else None
        ran[i] = ver is not None and bool(ver.searched.any())  # read inside the timed call: a few attribute reads

    t = call_times(call, iters, warmup, warm=lambda _: controller.act(scene()))
    return {"searched": float(ran.mean()), "no_search": summary_ms(t[~ran]) if (~ran).any() else None,
            "search": summary_ms(t[ran]) if ran.any() else None}


def mpc_latency(scenes: Observation | list[Observation], warmup: int = WARMUP, iters: int = ITERS
                ) -> dict[str, float] | None:
    """The acados MPC's decision time on the same scenes (None if acados is unavailable)."""
    try:
        mpc = MPCController()
    except AcadosUnavailable:
        return None
    return act_timings(mpc, scenes, warmup, iters)


def write_latency(report: dict[str, Any], out: str | os.PathLike) -> None:
    """``latency.json``, ``latency.txt`` (the printed table) and ``latency.png`` (:func:`plot_latency`) under ``out``."""
    write_json(Path(out) / "latency.json", report)
    write_text(Path(out) / "latency.txt", format_latency(report))
    plot_latency(report, Path(out) / "latency.png")


def read_latency(path: str | os.PathLike) -> dict[str, Any]:
    """A ``latency.json`` (verified: format, version, content hash)."""
    return read_json(path, FORMAT, VERSION, "latency report")


def format_latency(report: dict[str, Any]) -> str:
    """The printed Table IV: the machine, the run's setting, then per batch and precision every stage's times."""
    lines = [f"on {machine.describe(report['machine'])}" if "machine" in report else "on an unrecorded machine",
             f"backend {report['backend']}, {report['threads']} thread(s) at batch 1, {report['batch_threads']} for "
             f"larger batches; parameters "
             f"{report['footprint']['parameters_mb']:.3f} MB, bank payload {report['footprint']['bank_payload_mb']:.2f} MB "
             f"({report['footprint']['bank_size']} entries), recall@5 {report['recall_at_5']:.3f}; load average "
             f"{report['load_average'][0]:.2f} before, {report['load_average_after'][0]:.2f} after"]
    for key, stages in report["results"].items():
        lines.append(f"{key}: ERAController.act, end to end and stage by stage inside the same calls")
        head, *body = text_table(["stage", "mean", "p50", "p95", "p99"],
                                 [[stage, *(f"{t[k]:.4f}" for k in ("mean_ms", "p50_ms", "p95_ms", "p99_ms"))]
                                  for stage, t in stages.items()], widths=(20, 9, 9, 9, 9), sep="", indent="  ")
        lines += [head + "  (ms)", *body]
        inst, e2e = stages["instrumented_total"]["mean_ms"], stages["end_to_end"]["mean_ms"]
        lines.append(f"  the stages sum to the instrumented call ({inst:.4f} ms mean), {inst / e2e:.2f}x the "
                     f"uninstrumented end to end")
    for key, rate in report.get("decisions_per_s", {}).items():
        lines.append(f"decisions/s at {key} (float32): {rate:,.0f}")
    for key, t in report.get("unverified", {}).items():
        lines.append(f"ERA without verification, {key}: mean {t['mean_ms']:.3f} ms, p50 {t['p50_ms']:.3f} ms")
    for key, t in report.get("planner", {}).items():
        lines.append(f"planner:cv (the search on the raw list's forecast), {key}: mean {t['mean_ms']:.3f} ms, "
                     f"p50 {t['p50_ms']:.3f} ms")
    for name, label in (("planner_tracked", "planner (deployed: the search on the world model's forecast)"),
                        ("era_tracked", "era (deployed: verified ERA, its check on the world model's forecast)")):
        for key, t in report.get(name, {}).items():
            lines.append(f"{label}, {key}: mean {t['mean_ms']:.3f} ms, p50 {t['p50_ms']:.3f} ms")
    for block, split in report.get("era_tracked_by_search", {}).items():
        sides = [f"{name} {t['p50_ms']:.3f} ms p50 ({t['p99_ms']:.3f} p99)" if t else f"{name}: none"
                 for name, t in (("without the wide search", split["no_search"]), ("with it", split["search"]))]
        lines.append(f"era (deployed), batch1, {block} scenes, split by its check's wide search (run on "
                     f"{split['searched']:.0%} of the calls): {'; '.join(sides)}; the planner on the same scenes "
                     f"{split['planner']['p50_ms']:.3f} ms p50")
    for key, t in report.get("vpf", {}).items():
        lines.append(f"VPF, {key}: mean {t['mean_ms']:.3f} ms, p50 {t['p50_ms']:.3f} ms")
    for key, t in report.get("mppi", {}).items():
        lines.append(f"mppi (deployed: pytorch-mppi on the world model's forecast, the planner's cost), {key}: "
                     f"mean {t['mean_ms']:.3f} ms, p50 {t['p50_ms']:.3f} ms ({t['iterations']} timed calls)")
    mpc = report.get("mpc_batch1")
    if mpc:
        lines.append(f"acados MPC decision, batch 1: mean {mpc['mean_ms']:.3f} ms, p50 {mpc['p50_ms']:.3f} ms; "
                     f"ERA is {report['era_speedup_over_mpc']:.1f}x faster")
    return "\n".join(lines)


def latency_rows(report: dict[str, Any]) -> list[tuple[str, str, dict[str, float]]]:
    """``(controller, batch, timings)`` of every ``act()`` the report timed on the same scenes: ERA as
    deployed (its checkpoint's settings), ERA without the check, ERA and the planner on tracks, the planner, MPPI on
    tracks, VPF and the MPC."""
    verified = "verified" if any(k.endswith("batch1") for k in report.get("unverified", {})) else "as deployed"
    rows = [(f"ERA ({verified}, raw list)", key.split("/")[-1], t["end_to_end"]) for key, t in report["results"].items()
            if key.startswith("float32/")]
    for name, label in (("unverified", "ERA (unverified)"), ("era_tracked", "ERA (world model)"),
                        ("planner", "planner (raw list)"), ("planner_tracked", "planner (world model)"),
                        ("mppi", "MPPI (world model)"), ("vpf", "VPF")):
        rows += [(label, key, t) for key, t in report.get(name, {}).items()]
    if report.get("mpc_batch1"):
        rows.append(("MPC (acados)", "batch1", report["mpc_batch1"]))
    return rows


def plot_latency(report: dict[str, Any], path: str | os.PathLike) -> Path:
    """``latency.png``: p50 and p99 of ``act()`` per controller at batch 1, and decisions per second at
    each larger batch, every bar labelled with its value."""
    from era.artifacts.plots import pyplot, save_figure

    plt = pyplot()
    from matplotlib.ticker import FuncFormatter

    rows = latency_rows(report)
    batches = sorted({b for _, b, _ in rows}, key=lambda b: int(b[5:]))
    fig, axes = plt.subplots(1, len(batches), figsize=(5.2 * len(batches), 3.6), squeeze=False)
    for ax, batch in zip(axes[0], batches):
        mine = [(name, t) for name, b, t in rows if b == batch]
        names = [n for n, _ in mine]
        y = np.arange(len(mine))
        if batch == "batch1":
            for off, key, label in ((-0.2, "p50_ms", "p50"), (0.2, "p99_ms", "p99")):
                values = [t[key] for _, t in mine]
                ax.barh(y + off, values, 0.4, label=label)
                for yi, v in zip(y, values):
                    ax.text(v, yi + off, f" {v:.2f}", va="center", fontsize=7)
            ax.set_xlabel("act() time (ms), one decision")
            ax.legend(loc="best", fontsize=8)
        else:
            n = int(batch[5:])
            values = [n / (t["mean_ms"] / 1e3) for _, t in mine]
            ax.barh(y, values, 0.6, color="tab:green")
            for yi, v in zip(y, values):
                ax.text(v, yi, f" {v:,.0f}", va="center", fontsize=7)
            ax.set_xscale("log")  # the controllers span orders of magnitude
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:,.0f}"))
            ax.set_xlabel(f"decisions per second at batch {n} (log scale)")
        ax.margins(x=0.18)
        ax.set_yticks(y, names, fontsize=8)
        ax.invert_yaxis()
        ax.grid(axis="x", alpha=0.3)
        ax.set_title(f"{batch.replace('batch', 'batch ')}, the same engaged scenes", fontsize=9)
    fig.suptitle(f"era latency: {report['footprint']['bank_size']:,} entries, index {report['backend']}, "
                 f"{report['threads']} thread(s)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)
