"""The benchmark as the CLI runs it: methods and checkpoints from their flags, the run, the printed
table (``era bench`` and ``era demo``)."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

from era import __version__
from era.cli.flags import comma_list
from era.config import to_dict
from era.errors import InputError
from era.eval.config import BenchConfig


def parse_models(text: str | None) -> dict[str, str]:
    """``bc=DIR,ppo=DIR`` -> ``{"bc": "DIR", "ppo": "DIR"}``."""
    models = {}
    for item in comma_list(text or ""):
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
    for item in comma_list(text):
        label, sep, path = item.partition("=")
        if not sep or not label.strip() or not path.strip():
            raise InputError(f"--checkpoint: expected DIR or LABEL=DIR pairs, got {item!r}")
        if label.strip() in labelled:
            raise InputError(f"--checkpoint: label {label.strip()!r} given twice")
        labelled[label.strip()] = path.strip()
    return labelled


def method_specs(methods: list[str], checkpoint: str | None, models: dict[str, str] | None = None,
                 index: str | None = None, forecast: list[str] | None = None,
                 warning_weights: list[float] | None = None, search_triggers: list[str] | None = None,
                 sensing_radii: list[float] | None = None) -> list:
    """The benchmark's labelled methods. With ``--checkpoint LABEL=DIR,...`` every ERA method
    expands to one row per checkpoint (``era`` -> ``LABEL``, ``era-nocws`` -> ``era-nocws:LABEL``),
    all on the same seeded episodes, so they can be compared pairwise; with ``--forecast RUNG,...``
    every method that forecasts the event list (the planner, mppi, ERA's check) expands to one row per rung
    (``METHOD:RUNG``; the default rung ``tracked`` keeps the plain name), with ``--warning-weights W,...`` every planner to
    one row per weighting of its warning terms (``METHOD:wW``; 1 keeps the plain name), and with ``--search-trigger
    T,...`` every ERA method with a check to one row per trigger of its wide search (``METHOD:T``), and with
    ``--sensing-radius R,...`` the oracle to one row per sensing radius (``oracle:Rm``: the true state of what an
    event trigger of that radius would list)."""
    from era.forecast.config import FORECASTS
    from era.retrieval.config import SEARCH_TRIGGERS

    specs = _checkpoint_specs(methods, checkpoint, models, index)
    axes = (("--forecast", "forecast", forecast, FORECASTS, lambda f: "" if f == "tracked" else f":{f}",
             "forecasts the event list (planner, era, ...)"),
            ("--warning-weights", "warning_weight", warning_weights, None, lambda w: "" if w == 1 else f":w{w:g}",
             "is the planner"),
            ("--search-trigger", "search_trigger", search_triggers, SEARCH_TRIGGERS, lambda t: f":{t}",
             "has a check with a wide search (era, era-seeded, ...)"),
            ("--sensing-radius", "sensing_radius", sensing_radii, None, lambda r: f":{r:g}m", "is the oracle"))
    for flag, option, values, allowed, suffix, takes in axes:
        if values:
            specs = _expand(specs, flag, option, values, allowed, suffix, takes)
    return specs


def _expand(specs: list, flag: str, option: str, values: list, allowed: tuple | None, suffix: Callable[[Any], str],
            takes: str) -> list:
    """Every spec whose method takes ``option``, one row per value of ``flag`` (its label plus ``suffix(value)``);
    the values distinct, and among ``allowed`` where given."""
    from era.controllers.registry import CONTROLLERS
    from era.eval.protocol import MethodSpec

    if len(set(values)) != len(values) or (allowed is not None and any(v not in allowed for v in values)):
        among = f" among {', '.join(allowed)}" if allowed is not None else ""
        raise InputError(f"{flag}: expected distinct values{among}, got {','.join(map(str, values))}")
    on = [s.name in CONTROLLERS and option in CONTROLLERS[s.name].options for s in specs]
    if not any(on):
        raise InputError(f"{flag}: none of the methods {takes}")
    out = []
    for s, t in zip(specs, on):
        out += [MethodSpec(s.label + suffix(v), s.name, {**s.options, option: v}) for v in values] if t else [s]
    return out


def _checkpoint_specs(methods: list[str], checkpoint: str | None, models: dict[str, str] | None,
                      index: str | None) -> list:
    """:func:`method_specs` before the forecast rungs."""
    from era.eval.protocol import MethodSpec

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
    from era.eval.metrics import compare_methods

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
              index: str | None = None, jitter: float = 0.0, record: bool = False, paired: str | None = None,
              forecast: list[str] | None = None, warning_weights: list[float] | None = None,
              search_triggers: list[str] | None = None, sensing_radii: list[float] | None = None) -> str:
    """Run the benchmark, write results under ``out`` and return the printed table (``record``:
    every episode's flight recording too, under ``out/recordings``; ``paired``: a method every
    other is compared with, episode by episode; ``A,B``: each in turn)."""
    from era.eval.protocol import run_methods
    from era.eval.report import format_table, write_results
    from era.parallel import current_backend
    from era.world.scenario import load_scenario

    if jitter and not scenario_path:
        raise InputError("--jitter: only applies to a --scenario")
    if not methods:
        raise InputError("--methods: expected at least one method name")
    scenario = load_scenario(scenario_path, cfg.world) if scenario_path else None
    cfg = replace(cfg, scenario_jitter=jitter)
    tic = time.perf_counter()
    record_dir = out / "recordings" if record else None
    specs = method_specs(methods, checkpoint, models, index, forecast, warning_weights, search_triggers,
                         sensing_radii)
    baselines = [] if paired is None else [p.strip() for p in paired.split(",") if p.strip()]
    for p in baselines:
        if p not in [s.label for s in specs]:
            raise InputError(f"--paired: {p!r} is not one of the methods ({', '.join(s.label for s in specs)})")
    result = run_methods(specs, cfg, scenario=scenario, progress=not quiet, record_dir=record_dir)
    meta = {"era_version": __version__, "methods": methods, "forecast": forecast, "warning_weights": warning_weights,
            "search_triggers": search_triggers, "sensing_radii": sensing_radii,
            "config": to_dict(cfg),
            "scenario": scenario_path, "checkpoint": checkpoint, "models": models, "index": index,
            "executor": current_backend(), "wall_s": round(time.perf_counter() - tic, 2)}
    write_results(result, out, meta)
    table = format_table(result.rows)
    for p in baselines:
        table += paired_lines(result, p, cfg)
    if scenario is not None:
        clear = "\n".join(f"  {r['method']}: min clearance per episode "
                          + ", ".join("-" if c is None else f"{c:.3f}" for c in r["min_clearance"])
                          for r in result.rows)
        table += clear + "\n"
    if record_dir is not None:
        from era.eval.recording import describe_recordings

        table += describe_recordings(record_dir) + "\n"
    return table
