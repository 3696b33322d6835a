"""The paper's findings as checks: each is evaluated on the paper's own numbers and on ours.

A finding is a claim about orderings or effects (which method wins, what an ablation
changes), never about absolute values, since our simulator is not the paper's. Each verdict is
``holds``, ``does not hold`` or ``inconclusive`` (or None when this run cannot test it, e.g. a
profile without later checkpoints). On our runs every ordering is judged from a paired bootstrap
comparison over the same seeded episodes (:func:`era.eval.metrics.compare_methods`), never from
point estimates alone; the paper published point values only, so its verdicts are read off them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from era.artifacts.io import read_json
from era.eval.config import BenchConfig
from era.eval.metrics import compare_methods
from era.eval.stats import DOES_NOT_HOLD, HOLDS, INCONCLUSIVE
from era.reproduce import paper
from era.reproduce.config import ReproduceConfig
from era.reproduce.layout import Layout, load_figures, pct, refinement_checkpoints, selected_label

#: Differences below this count as "unchanged" for rates.
SAME = 0.01
#: Fig. 3's claim: the local linear latent model explains more than this share of the latent variance.
EXPLAINED = 0.8

Verdict = str | None  # HOLDS, DOES_NOT_HOLD, INCONCLUSIVE, or None (not testable here)


@dataclass(frozen=True)
class Finding:
    claim: str
    paper: Verdict
    ours: Verdict
    paper_evidence: str
    evidence: str


Rows = dict[str, dict[str, dict[str, Any]]]  # block -> label -> row


def _index(rows: list[dict[str, Any]]) -> Rows:
    out: Rows = {}
    for r in rows:
        out.setdefault(r["block"], {})[r["method"]] = r
    return out


def _paper_rows(cfg: ReproduceConfig) -> Rows:
    """The paper's Table II under our labels (its deployed Ep. 100 stands for our deployed checkpoint)."""
    sel = selected_label(cfg)
    out: Rows = {}
    for block, rows in paper.TABLE2.items():
        out[block] = {k: dict(v) for k, v in rows.items()}
        out[block][sel] = dict(rows[f"era@ep{paper.DEPLOYED_EPISODE}"])
    return out


def _fmt(x: float | None) -> str:
    return "–" if x is None else f"{x:.4g}"


def combine(verdicts: list[Verdict]) -> Verdict:
    """A finding that must hold for every part: None if a part cannot be tested, ``does not hold``
    if any part does not, ``inconclusive`` if any part is, else ``holds``."""
    if any(v is None for v in verdicts):
        return None
    for v in (DOES_NOT_HOLD, INCONCLUSIVE):
        if v in verdicts:
            return v
    return HOLDS


def _fact(ok: bool) -> str:
    return HOLDS if ok else DOES_NOT_HOLD


class Judge:
    """Orderings between labelled rows of one run: paired bootstrap comparisons over the run's
    episodes when it has them, else (the paper's numbers) the point values."""

    def __init__(self, rows: Rows, episodes: list[dict[str, Any]] | None = None, bench: BenchConfig | None = None,
                 selected: str = ""):
        self.rows, self.episodes, self.bench, self.selected = rows, episodes, bench, selected

    def name(self, label: str) -> str:
        return "ERA" if label == self.selected else label

    def value(self, block: str, label: str, key: str) -> float | None:
        r = self.rows.get(block, {}).get(label)
        return None if r is None else r.get(key)

    def has(self, block: str, *labels: str) -> bool:
        return all(label in self.rows.get(block, {}) for label in labels)

    def difference(self, block: str, a: str, b: str, key: str) -> tuple[float, tuple[float, float] | None] | None:
        """``a − b`` on ``key`` and its paired 95 % interval (None without episodes)."""
        va, vb = self.value(block, a, key), self.value(block, b, key)
        if va is None or vb is None:
            return None
        if self.episodes is None:
            return va - vb, None
        c = compare_methods(self.episodes, block, a, b, key, ">", self.bench)
        return (va - vb if c.difference is None else c.difference), c.ci95

    def order(self, block: str, a: str, b: str, key: str, claim: str = ">") -> tuple[Verdict, str]:
        """Is ``a``'s ``key`` higher (``>``) or lower (``<``) than ``b``'s in ``block``?"""
        d = self.difference(block, a, b, key)
        if d is None:
            return None, f"{block}: missing rows"
        diff, ci = d
        text = f"{block}: {self.name(a)} {_fmt(self.value(block, a, key))} vs {self.name(b)} {_fmt(self.value(block, b, key))}"
        if self.episodes is None:
            return _fact(diff > 0 if claim == ">" else diff < 0), text
        lo, hi = ci if ci is not None else (None, None)
        if ci is None:
            verdict = INCONCLUSIVE
        elif (lo > 0 and claim == ">") or (hi < 0 and claim == "<"):
            verdict = HOLDS
        elif (hi < 0 and claim == ">") or (lo > 0 and claim == "<"):
            verdict = DOES_NOT_HOLD
        else:
            verdict = INCONCLUSIVE
        shown = f" (Δ {diff:+.4g} [{lo:+.4g}, {hi:+.4g}])" if ci is not None else f" (Δ {diff:+.4g}, no interval)"
        return verdict, text + shown

    def within(self, block: str, a: str, b: str, key: str, margin: float) -> tuple[Verdict, str]:
        """Is ``|a − b| < margin`` on ``key`` (an effect too small to matter)?"""
        d = self.difference(block, a, b, key)
        if d is None:
            return None, f"{block}: missing rows"
        diff, ci = d
        text = f"{block} {key}: Δ {diff:+.4g}" + (f" [{ci[0]:+.4g}, {ci[1]:+.4g}]" if ci is not None else "")
        if self.episodes is None:
            return _fact(abs(diff) < margin), text
        if ci is None:
            return INCONCLUSIVE, text
        if -margin < ci[0] and ci[1] < margin:
            return HOLDS, text
        if ci[0] >= margin or ci[1] <= -margin:
            return DOES_NOT_HOLD, text
        return INCONCLUSIVE, text


Check = Callable[[Judge], tuple[Verdict, str]]


def _all(parts: list[tuple[Verdict, str]]) -> tuple[Verdict, str]:
    return combine([v for v, _ in parts]), "; ".join(t for _, t in parts)


def evaluate_findings(rows: list[dict[str, Any]], cfg: ReproduceConfig, lay: Layout | None = None,
                      episodes: list[dict[str, Any]] | None = None, bench: BenchConfig | None = None) -> list[Finding]:
    """Every finding, on the paper's rows and on ours (judged from ``episodes``, the same run's
    per-episode records, when given; ``bench`` is that run's protocol)."""
    sel = selected_label(cfg)
    ours = Judge(_index(rows), episodes, bench or cfg.bench, sel)
    theirs = Judge(_paper_rows(cfg), selected=sel)
    checkpoints = [f"era@ep{e}" for e in refinement_checkpoints(cfg)]  # this run's: refine.episodes, save_every
    later = [f"era@ep{e}" for e in refinement_checkpoints(cfg) if e > cfg.ablation_episodes]
    paper_checkpoints = [f"era@ep{e}" for e in paper.CHECKPOINTS]
    paper_later = [f"era@ep{e}" for e in paper.CHECKPOINTS if e > paper.DEPLOYED_EPISODE]
    shares = " and ".join(f"{round(100 * f)} %" for f in cfg.fractions)
    blocks = ("medium", "extreme")

    def beats(block: str, a: str, others: list[str], key: str = "success_rate") -> Check:
        return lambda j: _all([j.order(block, a, o, key, ">") for o in others])

    def lowest(key: str, a: str, others: list[str]) -> Check:
        return lambda j: _all([j.order(b, a, o, key, "<") for b in blocks for o in others])

    def vpf_goal(j: Judge) -> tuple[Verdict, str]:
        g = [j.value(b, "vpf", "goal_reach_rate") for b in blocks]
        verdict = None if any(x is None for x in g) else _fact(all(x == 1.0 for x in g))
        return verdict, ", ".join(f"{b} {_fmt(x)}" for b, x in zip(blocks, g))

    def ablation_cws(j: Judge) -> tuple[Verdict, str]:
        return _all([p for b in blocks for p in (j.order(b, sel, "era-nocws", "success_rate", ">"),
                                                  j.order(b, "era-nocws", sel, "warning_rate", ">"))])

    def ablation_rphys(j: Judge) -> tuple[Verdict, str]:
        return _all([j.within(b, sel, "era-norphys", k, SAME) for b in blocks
                     for k in ("success_rate", "collision_rate", "warning_rate", "goal_reach_rate")])

    def early_gain(j: Judge) -> tuple[Verdict, str]:
        if sel == "era@ep0":
            return None, "no refined checkpoint"
        return _all([j.order(b, sel, "era@ep0", "success_rate", ">") for b in blocks])

    def saturation(j: Judge, later_labels: list[str]) -> tuple[Verdict, str]:
        """No later checkpoint beats the deployed one on extreme success by SAME or more."""
        if not later_labels:
            return None, "no checkpoint after the deployed one in this profile"
        parts = []
        for lab in later_labels:
            d = j.difference("extreme", lab, sel, "success_rate")
            if d is None:
                return None, "missing rows"
            diff, ci = d
            if j.episodes is None or ci is None:
                verdict = _fact(diff <= 0) if j.episodes is None else INCONCLUSIVE
            else:
                verdict = DOES_NOT_HOLD if ci[0] > 0 else (HOLDS if ci[1] < SAME else INCONCLUSIVE)
            parts.append((verdict, f"{lab} − deployed {diff:+.4g}" + (f" [{ci[0]:+.4g}, {ci[1]:+.4g}]" if ci else "")))
        return _all(parts)

    def faster(a: str, others: list[str], slower: bool) -> Check:
        return lambda j: _all([j.order(b, a, o, "reaction_time_ms", ">" if slower else "<") for b in blocks for o in others])

    def fractions(j: Judge) -> tuple[Verdict, str]:
        return _all([j.order(b, f"bc-{pct(f)}", f"era-{pct(f)}", "success_rate", ">") for f in cfg.fractions for b in blocks])

    def bank_grows(j: Judge, labels: list[str]) -> tuple[Verdict, str]:
        sizes = [j.value("medium", lab, "bank_size") for lab in labels]
        if len(sizes) < 2 or any(s is None for s in sizes):
            return None, "fewer than two checkpoints"
        return _fact(all(b > a for a, b in zip(sizes, sizes[1:]))), " → ".join(f"{s:,}" for s in sizes)

    medium_others, main_others = ["bc", "ppo", "mpc"], ["vpf", "bc", "ppo", "mpc"]
    checks: list[tuple[str, Check, Check | None]] = [
        ("In the medium block, ERA (deployed checkpoint) has the highest success rate among BC-IL, PPO and MPC.",
         beats("medium", sel, medium_others), None),
        ("In the extreme block, ERA (deployed checkpoint) has the highest success rate of all methods, VPF included.",
         beats("extreme", sel, main_others), None),
        ("The VPF teacher reaches the goal in every episode of both blocks.", vpf_goal, None),
        ("The VPF teacher has the lowest collision rate of the five methods in both blocks.",
         lowest("collision_rate", "vpf", [sel, "bc", "ppo", "mpc"]), None),
        ("PPO has the lowest success rate of the five methods in both blocks.",
         lowest("success_rate", "ppo", [sel, "vpf", "bc", "mpc"]), None),
        ("Removing CWS lowers the success rate and raises the warning rate in both blocks.", ablation_cws, None),
        (f"Removing R_phys changes no rate by {SAME} or more in either block (a weak auxiliary term).",
         ablation_rphys, None),
        ("Refinement's early bank growth raises the success rate over ERA-0 in both blocks.", early_gain, None),
        ("Later checkpoints do not beat the deployed one on extreme success (saturation).",
         lambda j: saturation(j, later), lambda j: saturation(j, paper_later)),
        ("ERA decides faster than the MPC.", faster(sel, ["mpc"], slower=False), None),
        ("ERA decides slower than VPF and BC-IL.", faster(sel, ["vpf", "bc"], slower=True), None),
        (f"With {shares} of the expert data, BC-IL's success rate exceeds ERA's in both blocks.", fractions, None),
        ("The knowledge bank grows at every checkpoint.",
         lambda j: bank_grows(j, checkpoints), lambda j: bank_grows(j, paper_checkpoints)),
    ]
    out = []
    for claim, check, paper_check in checks:
        p_ok, p_ev = (paper_check or check)(theirs)
        o_ok, o_ev = check(ours)
        out.append(Finding(claim, p_ok, o_ok, p_ev, o_ev))
    if lay is not None:
        out += _file_findings(lay)
    return out


def _file_findings(lay: Layout) -> list[Finding]:
    """Findings read from the experiments' files (Fig. 3 validation, Fig. 5 paths)."""
    out = []
    fig3 = sorted((lay.experiments / "fig3").glob("ep*/validate.json"))
    if fig3:
        v = read_json(fig3[-1], "era-validate", 1, "validation")
        ev = v.get("explained_variance")
        theirs = paper.FIG3["explained_variance"]
        out.append(Finding(f"The local linear latent model explains over {100 * EXPLAINED:.0f} % of the latent variance on a "
                           "held-out episode (Fig. 3).", _fact(theirs > EXPLAINED),
                           None if ev is None else _fact(ev > EXPLAINED), f"{theirs:.1%}",
                           f"{fig3[-1].parent.name}: {_fmt(ev)}"))
    if lay.figures_record.exists():
        same = load_figures(lay)["fig5_norphys_identical_path"]
        out.append(Finding("ERA and ERA w/o R_phys fly point-for-point identical paths on the Fig. 5 episode.", HOLDS,
                           _fact(bool(same)), "identical", "identical" if same else "different"))
    return out
