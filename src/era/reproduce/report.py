"""``report.md`` and ``report.html``: our numbers beside the paper's, generated from the run's files.

The report is a list of blocks (headings, paragraphs, tables, figures, lists, preformatted
text) rendered twice, to Markdown and to HTML, so both always say the same. Numbers come
from the experiments' JSON files; nothing is typed in by hand except the paper's values
(:mod:`era.reproduce.paper`). Each section (a table or paragraph of ``report.md``) is a function
that reads the experiments' files in the run folder and returns its blocks.
"""

from __future__ import annotations

import html
import re
from pathlib import Path
from typing import Any

from era import machine
from era.artifacts.io import file_sha256, read_json, write_json, write_text
from era.artifacts.tables import markdown_table
from era.eval.perf.latency import read_latency
from era.eval.perf.scale import read_scale
from era.eval.report import read_results
from era.eval.robustness import read_robustness
from era.eval.stats import DOES_NOT_HOLD, HOLDS, INCONCLUSIVE
from era.reproduce import paper
from era.reproduce.ablation import VARIANTS, ablation_table, comparison_table
from era.reproduce.config import ReproduceConfig
from era.reproduce.experiments import load_powered, load_table2
from era.reproduce.findings import Finding, evaluate_findings
from era.reproduce.layout import Layout, load_figures, refinement_checkpoints, selected_label, verified_label
from era.retrieval.config import PAPER_ERA
from era.train.refine.config import IMPROVED_REFINEMENT
from era.train.refine.state import checkpoint_name


def elapsed_s(spans: dict[str, tuple[float, float]]) -> float:
    """The time during which at least one stage was running: parallel runs count once, and the
    pauses between an interrupted run and its resumption not at all."""
    total, reach = 0.0, float("-inf")
    for start, end in sorted(spans.values()):
        if end > reach:
            total += end - max(start, reach)
            reach = end
    return total


def _wall_blocks(spans: dict[str, tuple[float, float]], cfg: ReproduceConfig) -> list[Block]:
    body = [[name, f"{end - start:,.1f}"] for name, (start, end) in spans.items()]
    busy, elapsed = sum(end - start for start, end in spans.values()), elapsed_s(spans)
    body.append(["sum of the stages", f"{busy:,.1f} ({busy / 60:.1f} min)"])
    body.append(["**wall time of the run**", f"**{elapsed:,.1f} ({elapsed / 60:.1f} min)**"])
    return [("table", ["Stage", "Wall time (s) on this machine"], body),
            ("p", f"Profile {cfg.profile!r}. The training runs run in parallel, so their times overlap: the "
                  "run's wall time counts each moment once (and not the pauses of an interrupted run). Stage "
                  "times are those of the process that performed each stage.")]


def build_report(lay: Layout, cfg: ReproduceConfig, spans: dict[str, tuple[float, float]],
                 unfinished: tuple[str, ...] = ()) -> list[Block]:
    """The report's blocks; an experiment named in ``unfinished`` (a partial report, written while
    the run is not done) is one line that says so instead of its section."""
    table = load_table2(lay)
    rows = table["rows"]
    powered = None if "powered" in unfinished else load_powered(lay)
    if powered is not None:
        findings = evaluate_findings(powered["rows"], cfg, lay, powered["episodes"], cfg.powered)
        decided_by = f"They are judged on the powered table ({cfg.powered.episodes} episodes per block, unseen seeds)."
    else:
        findings = evaluate_findings(rows, cfg, lay, table["episodes"], cfg.bench)
        why = ("The powered table is not finished yet" if "powered" in unfinished else
               "This profile has no powered protocol")
        decided_by = f"{why}, so they are judged on the {cfg.bench.episodes}-episode table, whose intervals are wide."
    sel = selected_label(cfg)
    eps = refinement_checkpoints(cfg)
    resume = (f"Not finished yet in this run: re-running `era reproduce --profile {cfg.profile} --out "
              f"{lay.out}` resumes it.")

    def section(name: str, make, heading: str | None = None) -> list[Block]:
        """``make()``'s blocks, or (under ``heading``, if the section has none of its own) the line
        saying the experiment is unfinished."""
        return [*([("h2", heading)] if heading else []), ("p", resume)] if name in unfinished else make()

    def figures() -> list[Block]:
        fig_info = load_figures(lay)
        return [
            ("h2", "Fig. 5: ablation"),
            ("p", f"Extreme episode {fig_info['fig5_episode']}; ERA and ERA w/o R_phys fly "
                  f"{'identical' if fig_info['fig5_norphys_identical_path'] else 'different'} paths "
                  "(the paper: point-for-point identical)."),
            ("img", "experiments/figures/fig5_ablation_trajectories.png", "Fig. 5 trajectories"),
            ("img", "experiments/figures/fig5_ablation_quality.png", "Fig. 5 quality"),
            ("h2", "Fig. 6: distance to intruders"), ("p", f"Medium episode {fig_info['fig6_episode']}."),
            ("img", "experiments/figures/fig6_distances.png", "Fig. 6"),
            ("h2", "Fig. 7: 3D trajectories"), ("img", "experiments/figures/fig7_trajectories.png", "Fig. 7"),
            ("h2", "Fig. 8: trajectory quality across methods (extreme, goal-reached)"),
            ("img", "experiments/figures/fig8_quality.png", "Fig. 8")]

    partial = ([("p", f"**A partial report**, written with `--report-only` while the run is not finished: "
                      f"{', '.join(unfinished)} {'is' if len(unfinished) == 1 else 'are'} still to come.")]
               if unfinished else [])
    blocks: list[Block] = [
        ("h1", f"ERA reproduction report (profile {cfg.profile})"), *partial,
        ("p", machine.made_on(table.get("meta", {}).get("machine") or machine.dispatch())),
        ("p", f"Every number below was produced by `era reproduce --profile {cfg.profile}` on this machine, from the "
              f"files under this folder; the paper's values (Isaac Sim, their hardware) stand beside ours. Our simulator "
              f"is not Isaac Sim, so absolute numbers differ; orderings and effects are what we compare. Refinement "
              f"checkpoints: {', '.join(checkpoint_name(e) for e in eps)}; the deployed checkpoint (ablations, data "
              f"fractions, figures) is {sel} (the paper's Ep. {paper.DEPLOYED_EPISODE}). Benchmark: {cfg.bench.episodes} "
              f"episodes per block, {cfg.bench.max_steps}-step limit (paper: {paper.BENCH_EPISODES} episodes, "
              f"{paper.BENCH_MAX_STEPS} steps)."),
        ("h2", "Findings"), *findings_blocks(findings, decided_by),
        ("h2", "Table II, powered: the table that decides the findings"),
        *section("powered", lambda: powered_blocks(powered, cfg)),
        ("h2", "Table II: unified metrics (the paper's protocol)"), *table2_blocks(rows, cfg),
        ("img", "experiments/table2/results.png", "safe / warning / collision fractions per method"),
        ("h2", "Table III: goal-reached episodes only"), *table3_blocks(rows, cfg),
        ("h2", "Fig. 3: latent-model validation"), *section("fig3", lambda: validation_blocks(lay)),
        ("h2", "Fig. 4: knowledge-bank scaling"),
        *section("fig4", lambda: [("img", "experiments/fig4/fig4.png", "Fig. 4")]),
        *section("figures", figures, heading="Figs. 5–8"),
        ("h2", "Table IV: latency breakdown"), *section("table4", lambda: latency_blocks(lay)),
        ("h2", "Table V and Fig. 9: knowledge-bank scalability"),
        *section("table5", lambda: scale_blocks(lay, cfg)),
        ("h2", "Beyond the paper: its limitations as benchmark blocks"),
        *section("robustness", lambda: robustness_blocks(lay, cfg)),
        ("h2", "Beyond the paper: the ablation of the refinement and verification levers"),
        *section("ablation", lambda: ablation_blocks(lay, cfg)),
        ("h2", "Wall time"), *_wall_blocks(spans, cfg),
    ]
    return blocks


# -- rendering --------------------------------------------------------------------------------------

def to_markdown(blocks: list[Block]) -> str:
    out = []
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            out.append("#" * int(kind[1]) + " " + b[1])
        elif kind == "p":
            out.append(b[1])
        elif kind == "pre":
            out.append("```\n" + b[1].rstrip() + "\n```")
        elif kind == "ul":
            out.append("\n".join(f"- {item}" for item in b[1]))
        elif kind == "img":
            out.append(f"![{b[2]}]({b[1]})")
        elif kind == "table":
            out.append("\n".join(markdown_table(b[1], b[2])))
    return "\n\n".join(out) + "\n"


def _inline(text: str) -> str:
    """HTML of a paragraph: escaped, with **bold** and `code`."""
    t = html.escape(text)
    t = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", t)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", t)


def to_html(blocks: list[Block], title: str) -> str:
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title><style>"
             "body{font-family:sans-serif;max-width:1200px;margin:2em auto;line-height:1.4}"
             "table{border-collapse:collapse;font-size:12px;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 6px}"
             "th{background:#f4f4f4}img{max-width:100%}</style></head><body>"]
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            parts.append(f"<{kind}>{_inline(b[1])}</{kind}>")
        elif kind == "p":
            parts.append(f"<p>{_inline(b[1])}</p>")
        elif kind == "pre":
            parts.append(f"<pre>{html.escape(b[1])}</pre>")
        elif kind == "ul":
            parts.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b[1]) + "</ul>")
        elif kind == "img":
            parts.append(f"<figure><img src='{html.escape(b[1])}' alt='{html.escape(b[2])}'>"
                         f"<figcaption>{html.escape(b[2])}</figcaption></figure>")
        elif kind == "table":
            head, body = b[1], b[2]
            parts.append("<table><tr>" + "".join(f"<th>{_inline(h)}</th>" for h in head) + "</tr>" +
                         "".join("<tr>" + "".join(f"<td>{_inline(str(c))}</td>" for c in row) + "</tr>" for row in body) +
                         "</table>")
    parts.append("</body></html>")
    return "\n".join(parts)


def report_images(blocks: list[Block]) -> list[str]:
    """Every figure file the report shows (relative to the run folder)."""
    return [b[1] for b in blocks if b[0] == "img"]


def write_report(lay: Layout, cfg: ReproduceConfig, spans: dict[str, tuple[float, float]],
                 unfinished: tuple[str, ...] = ()) -> Path:
    """Write ``report.md``, ``report.html`` and ``report.json``; ``spans`` are the stages' (start, end),
    ``unfinished`` the experiments a partial report leaves out (:func:`build_report`)."""
    blocks = build_report(lay, cfg, spans, unfinished)
    missing = [p for p in report_images(blocks) if not (lay.out / p).is_file()]
    if missing:
        raise FileNotFoundError(f"report: figures missing: {missing}")
    write_text(lay.out / "report.md", to_markdown(blocks))
    write_text(lay.out / "report.html", to_html(blocks, f"ERA reproduction ({cfg.profile})"))
    shown = ["report.md", "report.html", *report_images(blocks)]
    write_json(lay.out / "report.json", {"format": "era-reproduce-report", "version": 1, "profile": cfg.profile,
                                         "unfinished": list(unfinished),
                                         "files": {p: file_sha256(lay.out / p) for p in shown}})
    return lay.out / "report.md"


# -- the sections: each table or paragraph of report.md as blocks, read from the run's files --------------

Block = tuple  # ("h1"|"h2"|"h3"|"p"|"pre"|"ul"|"table"|"img", ...)


def _f(x: Any, digits: int = 4) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return f"{x:,}"
    if isinstance(x, float):
        return f"{x:.{digits}f}" if abs(x) < 100 else f"{x:,.1f}"
    return str(x)


def _paper_label(label: str, cfg: ReproduceConfig) -> str | None:
    """The paper's row for one of ours: same checkpoint, or the paper's Ep. 100 for the deployed
    checkpoint's variants (ablations, data fractions)."""
    if label.startswith("era@ep"):
        ep = int(label[6:])
        if ep == cfg.ablation_episodes and f"era@ep{ep}" not in paper.TABLE2["medium"]:
            return f"era@ep{paper.DEPLOYED_EPISODE}"
        return label
    return label


def era_settings_block(rows: list[dict[str, Any]], cfg: ReproduceConfig) -> Block:
    """Which ERA the ERA rows fly: the paper's, or ours with the coverage fallback, and how often the
    fallback flew (a fallback that flies most steps makes an ERA row measure the fallback)."""
    era = cfg.pretrain.era
    ours = [r for r in rows if r["method"].startswith("era+")]  # our improved refinement: it adds a gate
    if all(getattr(era, k) == v for k, v in PAPER_ERA.items()):
        text = ("The ERA rows fly the paper's ERA (`ERAConfig.paper()`): reliability acts only inside the "
                "softmax and there is no coverage fallback, so the retrieved action always flies; "
                f"`{verified_label(cfg)}` is the same checkpoint with every candidate checked against the event "
                "list's forecast before one flies (`era-verified`, ERA's deployed decision)")
        if not ours:
            return ("p", text + ".")
        return ("p", f"{text}; except the ERA+ rows (our improved refinement), whose reliability gate "
                     f"({IMPROVED_REFINEMENT['reliability_gate']:g}) hands a scene whose retrieved entries are all "
                     f"gated out to the on-board fallback: it flew {_share_range(ours)} of their engaged steps.")
    return ("p", f"The ERA rows fly ERA with our extensions, not the paper's ERA (reliability gate "
                 f"{era.reliability_floor:g}, coverage fallback {'on' if era.confidence_fallback else 'off'}): the "
                 f"coverage fallback flew {_share_range(rows)} of the ERA rows' engaged steps, and where it flies, a "
                 "row measures the fallback rather than retrieval.")


def _share_range(rows: list[dict[str, Any]]) -> str:
    """The range of the rows' coverage-fallback shares of engaged steps, e.g. ``0.2–0.9 %``."""
    shares = [r["coverage_fallback_rate"] for r in rows if r.get("coverage_fallback_rate") is not None]
    return f"{100 * min(shares):.1f}–{100 * max(shares):.1f} %" if shares else "–"


def table2_blocks(rows: list[dict[str, Any]], cfg: ReproduceConfig) -> list[Block]:
    cols = [("success_rate", "Success"), ("collision_rate", "Collision"), ("warning_rate", "Warning"),
            ("goal_reach_rate", "Goal reach"), ("avg_steps", "Avg steps"), ("reaction_time_ms", "React. ms"),
            ("bank_size", "Bank")]
    out: list[Block] = [era_settings_block(rows, cfg)]
    for block in dict.fromkeys(r["block"] for r in rows):
        head = ["Method", "Ep."] + [f"{h} (ours / paper)" for _, h in cols]
        body = []
        for r in (r for r in rows if r["block"] == block):
            p = paper.TABLE2.get(block, {}).get(_paper_label(r["method"], cfg) or "", {})
            body.append([r["method"], _f(r["refinement_episodes"])] +
                        [f"{_ci(r, k) if k.endswith('_rate') else _f(r[k], 1 if k == 'avg_steps' else 4)} / "
                         f"{_f(p.get(k), 1 if k == 'avg_steps' else 4)}" for k, _ in cols])
        out += [("h3", f"{block} block"), ("table", head, body)]
    return out


def table3_blocks(rows: list[dict[str, Any]], cfg: ReproduceConfig) -> list[Block]:
    out: list[Block] = []
    for block in dict.fromkeys(r["block"] for r in rows):
        head = ["Method", "Ep.", "Goal-reached episodes", "Success (ours / paper)", "Collision (ours / paper)",
                "Warning (ours / paper)", "Avg steps (ours / paper)"]
        body = []
        for r in (r for r in rows if r["block"] == block):
            p = paper.TABLE3.get(block, {}).get(_paper_label(r["method"], cfg) or "", {})
            body.append([r["method"], _f(r["refinement_episodes"]), f"{r['cond_episodes']}/{r['n_episodes']}"] +
                        [f"{_f(r[k], 1 if 'steps' in k else 4)} / {_f(p.get(k), 1 if 'steps' in k else 4)}"
                         for k in paper.TABLE3_COLUMNS])
        out += [("h3", f"{block} block, goal-reached episodes only"), ("table", head, body)]
    return out


def findings_blocks(findings: list[Finding], decided_by: str) -> list[Block]:
    groups = {HOLDS: [], DOES_NOT_HOLD: [], INCONCLUSIVE: [], None: []}
    for f in findings:
        groups[f.ours].append(f)
    n = {k: len(v) for k, v in groups.items()}
    out: list[Block] = [("p", f"Of the paper's {len(findings)} checked findings, {n[HOLDS]} "
                              f"{'holds' if n[HOLDS] == 1 else 'hold'} on our simulator, {n[DOES_NOT_HOLD]} "
                              f"{'does' if n[DOES_NOT_HOLD] == 1 else 'do'} not, {n[INCONCLUSIVE]} "
                              f"{'is' if n[INCONCLUSIVE] == 1 else 'are'} inconclusive, {n[None]} cannot be tested in "
                              f"this profile. {decided_by} Every "
                              "ordering is judged from the 95 % interval of a paired bootstrap comparison over the same "
                              "seeded episodes: it holds when the interval lies on the claimed side of 0, does not "
                              "hold when it lies on the other side, and is inconclusive otherwise. The paper's own "
                              "verdicts are read off its point values (it gives no intervals).")]
    titles = {HOLDS: "Hold here", DOES_NOT_HOLD: "Do not hold here", INCONCLUSIVE: "Inconclusive here",
              None: "Not testable in this profile"}
    for verdict, title in titles.items():
        if groups[verdict]:
            out += [("h3", title), ("ul", [f"**{f.claim}** Paper ({f.paper or 'untestable'}): {f.paper_evidence}. "
                                           f"Ours: {f.evidence}." for f in groups[verdict]])]
    return out


def _ci(r: dict[str, Any], key: str) -> str:
    ci = r.get(f"{key}_ci95")
    return _f(r.get(key)) + ("" if not ci else f" [{ci[0]:.3f}, {ci[1]:.3f}]")


def powered_blocks(table: dict[str, Any] | None, cfg: ReproduceConfig) -> list[Block]:
    """The powered Table II: every rate with its 95 % bootstrap interval, the per-flight figures."""
    if table is None:
        return [("p", "This profile has no powered protocol (`--profile full` runs one); the findings above are "
                      f"judged on the {cfg.bench.episodes}-episode table below.")]
    p = cfg.powered
    out: list[Block] = [("p", f"{p.episodes} episodes per block on protocol seed {p.seed}, which no training stage "
                              f"uses (data set seed {cfg.dataset.seed}, refinement {cfg.refine.seed}, PPO "
                              f"{cfg.ppo.seed}; the paper's table uses {cfg.bench.seed}); {p.max_steps}-step limit. "
                              "Rates with 95 % bootstrap intervals (BCa, whole episodes resampled). `oracle` is the "
                              "privileged planner that sees every intruder's true motion: the ceiling, not a "
                              "deployable controller.")]
    keys = [("success_rate", "Success"), ("collision_rate", "Collision"), ("warning_rate", "Warning"),
            ("goal_reach_rate", "Goal reach"), ("crash_free_rate", "Crash-free flights"), ("deadlock_rate", "Deadlock")]
    for block in dict.fromkeys(r["block"] for r in table["rows"]):
        head = ["Method", "Ep.", "N"] + [h for _, h in keys] + ["Min clearance p5 (m)", "React. ms"]
        body = [[r["method"], _f(r["refinement_episodes"]), _f(r["n_episodes"])] + [_ci(r, k) for k, _ in keys]
                + [_f(r.get("min_clearance_p5"), 3), _f(r["reaction_time_ms"])]
                for r in table["rows"] if r["block"] == block]
        out += [("h3", f"{block} block (powered)"), ("table", head, body)]
    return out


def latency_blocks(lay: Layout) -> list[Block]:
    path = lay.experiments / "table4" / "latency.json"
    if not path.exists():
        return []
    rep = read_latency(path)
    res = rep["results"]
    f32 = res.get("float32/batch1", {})
    stages = [st for st in f32 if st != "instrumented_total"] + [st for st in paper.TABLE4 if st not in f32]
    body = [[stage.replace("_", " "), _f(f32.get(stage, {}).get("p50_ms")), _f(f32.get(stage, {}).get("mean_ms")),
             _f(f32.get(stage, {}).get("p99_ms")), *(_f(v) for v in paper.TABLE4.get(stage, (None, None)))]
            for stage in stages]
    fp = rep["footprint"]
    era, mpc = (paper.TABLE2["medium"][m]["reaction_time_ms"] for m in (f"era@ep{paper.DEPLOYED_EPISODE}", "mpc"))
    lines = [f"Backend {rep['backend']}, {rep['threads']} thread(s) at batch 1, {rep['batch_threads']} for larger "
             f"batches, {rep['warmup']} warm-up + {rep['iterations']} timed calls. Parameters {fp['parameters_mb']:.3f} MB "
             f"(paper {paper.FOOTPRINT['parameters_mb']} MB), bank payload {fp['bank_payload_mb']:.2f} MB for "
             f"{fp['bank_size']:,} entries (paper {paper.FOOTPRINT['bank_payload_mb']} MB for "
             f"{paper.TABLE5[paper.DEPLOYED_EPISODE][0]:,})."]
    for key, rate in rep.get("decisions_per_s", {}).items():
        lines.append(f"Decisions per second at {key}: {rate:,.0f}.")
    if rep.get("mpc_batch1"):
        lines.append(f"acados MPC on the same observation: {rep['mpc_batch1']['mean_ms']:.3f} ms mean; ERA is "
                     f"{rep['era_speedup_over_mpc']:.1f}x faster (paper: {era:.2f} vs {mpc:.2f} ms, about {mpc / era:.0f}x).")
    lines.append("Ours times act() on one observation (what a control loop pays), stages inside it; float16 is not "
                 "measured (this CPU emulates it, 5-7x slower than float32).")
    return [("table", ["Stage", "ours FP32 p50 ms", "ours FP32 mean ms", "ours FP32 p99 ms", "paper FP32 (Jetson)",
                       "paper FP16 (Jetson)"], body), ("p", " ".join(lines))]


def scale_blocks(lay: Layout, cfg: ReproduceConfig) -> list[Block]:
    path = lay.experiments / "table5" / "scale.json"
    if not path.exists():
        return []
    rows = read_scale(path)["rows"]
    labels = list(dict.fromkeys(r["label"] for r in rows))
    backends = list(dict.fromkeys(r["backend"] for r in rows))
    head = ["Bank", "Entries", "Payload MB"] + [f"{b} mean / p95 ms, recall@5" for b in backends] + \
        ["paper (entries, MB, mean / p95 ms)"]
    body = []
    for label in labels:
        rs = {r["backend"]: r for r in rows if r["label"] == label}
        any_r = next(iter(rs.values()))
        ep = int(label[2:]) if label.startswith("ep") else None
        p = paper.TABLE5.get(ep) if ep is not None else None
        body.append([label, _f(any_r["bank_size"]), _f(any_r["payload_mb"], 2)] +
                    [f"{_f(rs[b]['mean_ms'], 3)} / {_f(rs[b]['p95_ms'], 3)}, {_f(rs[b]['recall_at_5'], 3)}" if b in rs else "–"
                     for b in backends] +
                    [f"{p[0]:,}, {p[1]}, {p[2]} / {p[3]}" if p else "–"])
    return [("table", head, body), ("img", "experiments/table5/fig9_scale.png", "Fig. 9: latency and memory against bank size")]


def robustness_blocks(lay: Layout, cfg: ReproduceConfig) -> list[Block]:
    path = lay.experiments / "robustness" / "robustness.json"
    if cfg.robustness is None or not path.exists():
        return [("p", f"Not run in profile {cfg.profile} (`era reproduce --profile full` runs it; `era robustness` "
                      "runs it alone).")]
    data = read_robustness(path)
    rc = data["config"]
    body = [[r["method"], r["condition"], f"{r['crash_free_rate']:.2f}{_interval_text(r['crash_free_rate_ci95'])}",
             "" if r["crash_free_change"] is None else f"{r['crash_free_change']:+.2f}",
             f"{r['goal_reach_rate']:.2f}{_interval_text(r['goal_reach_rate_ci95'])}",
             "" if r["goal_reach_change"] is None else f"{r['goal_reach_change']:+.2f}"] for r in data["pooled"]]
    out: list[Block] = [
        ("p", f"Blocks {', '.join(rc['blocks'])} ({rc['episodes']} episodes each) under every perception / dynamics "
              f"condition; crash-free and goal-reaching flights pooled over the blocks, 95 % bootstrap intervals, "
              f"change from {rc['conditions'][0]}. The oracle sees the true state whatever the perception."),
        ("table", ["Method", "Condition", "crash-free", "change", "goal reached", "change"], body),
        ("img", "experiments/robustness/robustness.png", "crash-free flights per method and condition"),
    ]
    paired = data.get("paired") or []
    if paired:
        ref = paired[0]["reference"]
        num = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
        out += [("p", f"Against {ref}, episode by episode ({rc['conditions'][0]}): the paired bootstrap of the "
                      "per-episode difference, 95 %; success higher, collision steps per flight lower."),
                ("table", ["Block", "Method", "Metric", "method", ref, "difference", "verdict"],
                 [[r["block"], r["method"], r["metric"].replace("_", " "), num(r["value"]), num(r["reference_value"]),
                   ("-" if r["difference"] is None else f"{r['difference']:+.3f}")
                   + ("" if r["ci95"] is None else f" [{r['ci95'][0]:+.3f}, {r['ci95'][1]:+.3f}]"), r["verdict"]]
                  for r in paired])]
    cws = data.get("cws")
    if cws and cws.get("all", {}).get("retrievals"):
        a = cws["all"]
        out.append(("p", f"CWS on the fork blocks (ERA, {cws['episodes_per_block']} episodes per block): of "
                         f"{a['retrievals']:,} retrievals, {a['multi_cluster']:,} had accepted candidates in 2+ clusters "
                         f"and {a['opposite_pair']:,} an opposite pair (cosine < 0); the CWS action differs from the "
                         f"plain weighted mean by {a['cws_vs_mean_mean']:.3f} m/s on average (> 0.5 m/s in "
                         f"{100 * a['cws_vs_mean_over_0.5']:.1f} % of retrievals)."))
    return out


def ablation_blocks(lay: Layout, cfg: ReproduceConfig) -> list[Block]:
    """The ablation (``era ablate``): every row with its intervals, then the paired verdicts
    (the cells of ``ablation.md``)."""
    folder = lay.experiments / "ablation"
    if cfg.ablation is None or not (folder / "comparisons.json").exists():
        return [("p", f"Not run in profile {cfg.profile} (`era reproduce --profile full` runs it; `era ablate` "
                      "runs it alone).")]
    ab, rows = cfg.ablation, read_results(folder / "results.json")["rows"]
    comparisons = read_json(folder / "comparisons.json", "era-ablation-comparisons", 1, "ablation comparisons")
    out: list[Block] = [
        ("p", f"Each row refined for {ab.refine.episodes} episodes from an ERA-0 (`era-0[given]`: this run's, on "
              f"the paper's data; the others pretrained as it was on the covering data sets; a decision-time row "
              f"such as `verify` is its ERA-0, read against the unverified one) and benchmarked on "
              f"{ab.bench.episodes} episodes per block (seed {ab.bench.seed}, which no training stage uses) beside "
              "the VPF teacher, the deployable planner and the oracle; 95 % bootstrap intervals over episodes."),
        ("ul", [f"`{row}`: {VARIANTS[row].what}" for row in ab.rows])]
    for block in ab.bench.blocks:
        out += [("h3", f"Ablation, {block}"), ("table", *ablation_table(rows, block))]
    out += [("h3", "Ablation: paired comparisons (same episodes)"),
            ("table", *comparison_table(comparisons["comparisons"]))]
    return out


def _interval_text(ci: Any) -> str:
    return "" if not ci else f" [{ci[0]:.2f}, {ci[1]:.2f}]"


def validation_blocks(lay: Layout) -> list[Block]:
    body, imgs = [], []
    for d in sorted((lay.experiments / "fig3").glob("ep*")):
        v = read_json(d / "validate.json", "era-validate", 1, "validation")
        body.append([d.name, _f(v["transitions"]), _f(v["mse"]), _f(v["latent_variance"]), _f(v["explained_variance"]),
                     _f(v["negative_delta_v_fraction"])])
        imgs.append(("img", f"experiments/fig3/{d.name}/validate.png", f"Fig. 3 for {d.name}"))
    body.append([f"paper (Ep. {paper.DEPLOYED_EPISODE})", "–", _f(paper.FIG3["mse"]), _f(paper.FIG3["latent_variance"]),
                 _f(paper.FIG3["explained_variance"]), "–"])
    return [("table", ["Checkpoint", "Transitions", "One-step MSE", "Latent variance", "Explained variance",
                       "ΔV < 0 fraction"], body),
            ("p", "Our MSE is per latent dimension, as is the variance it is compared with; the paper's σ² = "
                  f"{paper.FIG3['latent_variance']:.2f} belongs to its own latent scale, so compare explained "
                  "variances."), *imgs]
