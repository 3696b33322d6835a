"""``report.md`` and ``report.html``: our numbers beside the paper's, generated from the run's files.

The report is a list of blocks (headings, paragraphs, tables, figures, lists, preformatted
text) rendered twice, to Markdown and to HTML, so both always say the same. Numbers come
from the experiments' JSON files; nothing is typed in by hand except the paper's values
(:mod:`era.reproduce.paper`). The sections themselves are in :mod:`era.reproduce.report_sections`.
"""

from __future__ import annotations

import html
import re
from pathlib import Path

from era.artifacts.io import file_sha256, write_json, write_text
from era.artifacts.tables import markdown_table
from era.reproduce import paper
from era.reproduce import report_sections as sections
from era.reproduce.config import ReproduceConfig
from era.reproduce.experiments import load_powered, load_table2
from era.reproduce.findings import evaluate_findings
from era.reproduce.layout import Layout, load_figures, refinement_checkpoints, selected_label
from era.reproduce.report_sections import Block
from era.train.refine_state import checkpoint_name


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
        ("p", f"Every number below was produced by `era reproduce --profile {cfg.profile}` on this machine, from the "
              f"files under this folder; the paper's values (Isaac Sim, their hardware) stand beside ours. Our simulator "
              f"is not Isaac Sim, so absolute numbers differ; orderings and effects are what we compare. Refinement "
              f"checkpoints: {', '.join(checkpoint_name(e) for e in eps)}; the deployed checkpoint (ablations, data "
              f"fractions, figures) is {sel} (the paper's Ep. {paper.DEPLOYED_EPISODE}). Benchmark: {cfg.bench.episodes} "
              f"episodes per block, {cfg.bench.max_steps}-step limit (paper: {paper.BENCH_EPISODES} episodes, "
              f"{paper.BENCH_MAX_STEPS} steps)."),
        ("h2", "Findings"), *sections.findings_blocks(findings, decided_by),
        ("h2", "Table II, powered: the table that decides the findings"),
        *section("powered", lambda: sections.powered_blocks(powered, cfg)),
        ("h2", "Table II: unified metrics (the paper's protocol)"), *sections.table2_blocks(rows, cfg),
        ("img", "experiments/table2/results.png", "safe / warning / collision fractions per method"),
        ("h2", "Table III: goal-reached episodes only"), *sections.table3_blocks(rows, cfg),
        ("h2", "Fig. 3: latent-model validation"), *section("fig3", lambda: sections.validation_blocks(lay)),
        ("h2", "Fig. 4: knowledge-bank scaling"),
        *section("fig4", lambda: [("img", "experiments/fig4/fig4.png", "Fig. 4")]),
        *section("figures", figures, heading="Figs. 5–8"),
        ("h2", "Table IV: latency breakdown"), *section("table4", lambda: sections.latency_blocks(lay)),
        ("h2", "Table V and Fig. 9: knowledge-bank scalability"),
        *section("table5", lambda: sections.scale_blocks(lay, cfg)),
        ("h2", "Beyond the paper: its limitations as benchmark blocks"),
        *section("robustness", lambda: sections.robustness_blocks(lay, cfg)),
        ("h2", "Beyond the paper: the ablation of the refinement and verification levers"),
        *section("ablation", lambda: sections.ablation_blocks(lay, cfg)),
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
