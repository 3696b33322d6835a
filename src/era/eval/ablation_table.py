"""The ablation's verdicts and tables: paired comparisons of every refined variant, and the
markdown of ``ablation.md`` (whose cells the reproduction report renders too)."""

from __future__ import annotations

from typing import Any

from era.artifacts.tables import markdown_table
from era.eval.ablation_variants import VARIANTS, baseline, era0_label, row_label
from era.eval.config import AblationConfig
from era.eval.metrics import compare_methods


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
