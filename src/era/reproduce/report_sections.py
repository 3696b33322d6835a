"""The report's sections: each table or paragraph of ``report.md`` as blocks, our numbers beside the
paper's (:mod:`era.reproduce.paper`), read from the experiments' files in the run folder.
"""

from __future__ import annotations

from typing import Any

from era.artifacts.io import read_json
from era.reproduce.ablation import VARIANTS, ablation_table, comparison_table
from era.eval.latency import read_latency
from era.eval.report import read_results
from era.eval.robustness import read_robustness
from era.eval.scale import read_scale
from era.eval.stats import DOES_NOT_HOLD, HOLDS, INCONCLUSIVE
from era.reproduce import paper
from era.reproduce.config import ReproduceConfig
from era.reproduce.findings import Finding
from era.reproduce.layout import Layout, verified_label
from era.retrieval.config import PAPER_ERA
from era.train.refine_config import IMPROVED_REFINEMENT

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

