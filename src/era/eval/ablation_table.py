"""The ablation's verdicts and tables: paired comparisons of every refined variant, and the
markdown of ``ablation.md`` (whose cells the reproduction report renders too)."""

from __future__ import annotations

from typing import Any

from era.artifacts.tables import markdown_table
from era.eval.ablation_variants import VARIANTS, era0_label, variant_label
from era.eval.config import AblationConfig
from era.eval.metrics import compare_methods


def compare(rows: list[dict[str, Any]], episodes: list[dict[str, Any]], cfg: AblationConfig) -> list[dict[str, Any]]:
    """Paired comparisons of every ERA-N, per block: its success rate with its ERA-0's (``>``) and
    the VPF's (``>``), its collision steps per flight with the VPF's (``<``), and the share of the
    VPF → oracle success gap it closes."""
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
        lines += [f"\n## {block}\n", *markdown_table(*ablation_table(rows, block))]
    lines += ["\n## Paired comparisons (same episodes)\n", *markdown_table(*comparison_table(comparisons))]
    return "\n".join(lines) + "\n"
