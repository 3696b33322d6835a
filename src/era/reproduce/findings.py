"""The paper's findings as checks: each is evaluated on the paper's own numbers and on ours.

A finding is a claim about orderings or effects (which method wins, what an ablation
changes), never about absolute values, since our simulator is not the paper's. Each check
returns True / False, or None when this run cannot test it (e.g. a profile without later
checkpoints).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from ..config import ReproduceConfig
from ..io import read_json
from . import paper
from .experiments import load_figures, refinement_checkpoints, selected_label
from .pipeline import Layout, pct

#: Differences below this count as "unchanged" for rates.
SAME = 0.01


@dataclass(frozen=True)
class Finding:
    claim: str
    paper: bool | None
    ours: bool | None
    paper_evidence: str
    evidence: str


Rows = dict[str, dict[str, dict[str, Any]]]  # block -> label -> row


def _index(rows: list[dict[str, Any]]) -> Rows:
    out: Rows = {}
    for r in rows:
        out.setdefault(r["difficulty"], {})[r["method"]] = r
    return out


def _paper_rows(cfg: ReproduceConfig) -> Rows:
    """The paper's Table II under our labels (its Ep. 100 stands for our deployed checkpoint)."""
    sel = selected_label(cfg)
    out: Rows = {}
    for block, rows in paper.TABLE2.items():
        out[block] = {k: dict(v) for k, v in rows.items()}
        out[block][sel] = dict(rows["era@ep100"])
    return out


def _v(rows: Rows, block: str, label: str, key: str) -> float | None:
    r = rows.get(block, {}).get(label)
    return None if r is None else r.get(key)


def _name(label: str, sel: str) -> str:
    return "ERA" if label == sel else label


def _fmt(x: float | None) -> str:
    return "–" if x is None else f"{x:.4g}"


Check = Callable[[Rows], tuple[bool | None, str]]


def _get(r: Rows, block: str, labels: list[str], key: str) -> list[Any] | None:
    """``key`` of each labelled row in ``block``; None if any row or value is missing."""
    vals = [_v(r, block, lab, key) for lab in labels]
    return None if any(v is None for v in vals) else vals


def _each(items: Any, judge: Callable[[Any], tuple[bool, str] | None]) -> tuple[bool | None, str]:
    """A finding that must hold for every item (block, fraction, ...): all verdicts and their texts,
    or None if a row is missing for any."""
    verdicts = [judge(i) for i in items]
    if any(v is None for v in verdicts):
        return None, "missing rows"
    return all(ok for ok, _ in verdicts), "; ".join(text for _, text in verdicts)


def _all(*vals: bool | None) -> bool | None:
    return None if any(v is None for v in vals) else all(vals)


def evaluate_findings(rows: list[dict[str, Any]], cfg: ReproduceConfig, lay: Layout | None = None) -> list[Finding]:
    """Every finding, on the paper's rows and on ours."""
    sel = selected_label(cfg)
    ours, theirs = _index(rows), _paper_rows(cfg)
    later = [f"era@ep{e}" for e in refinement_checkpoints(cfg) if e > cfg.ablation_episodes]
    blocks = ("medium", "extreme")

    def beats(block: str, a: str, others: list[str], key: str = "success_rate") -> Check:
        def check(r: Rows) -> tuple[bool | None, str]:
            va = _v(r, block, a, key)
            vs = {o: _v(r, block, o, key) for o in others}
            if va is None or any(v is None for v in vs.values()):
                return None, "missing rows"
            ok = all(va > v for v in vs.values())
            return ok, f"{_name(a, sel)} {_fmt(va)} vs " + ", ".join(f"{o} {_fmt(v)}" for o, v in vs.items())
        return check

    def lowest(key: str, a: str, others: list[str]) -> Check:
        def judge(r: Rows, b: str) -> tuple[bool, str] | None:
            vals = _get(r, b, [a, *others], key)
            if vals is None:
                return None
            va, vs = vals[0], vals[1:]
            if all(va <= v for v in vs):
                return True, f"{b}: {a} {_fmt(va)}, others ≥ {_fmt(min(vs))}"
            return False, f"{b}: {a} {_fmt(va)}, lowest other {_fmt(min(vs))} ({_name(others[vs.index(min(vs))], sel)})"
        return lambda r: _each(blocks, lambda b: judge(r, b))

    def vpf_goal(r: Rows) -> tuple[bool | None, str]:
        g = [_v(r, b, "vpf", "goal_reach_rate") for b in blocks]
        return _all(*[None if x is None else x == 1.0 for x in g]), ", ".join(f"{b} {_fmt(x)}" for b, x in zip(blocks, g))

    def ablation_cws(r: Rows) -> tuple[bool | None, str]:
        def judge(b: str) -> tuple[bool, str] | None:
            succ, warn = _get(r, b, [sel, "era-nocws"], "success_rate"), _get(r, b, [sel, "era-nocws"], "warning_rate")
            if succ is None or warn is None:
                return None
            (s0, s1), (w0, w1) = succ, warn
            return s1 < s0 and w1 > w0, f"{b}: success {_fmt(s0)} → {_fmt(s1)}, warning {_fmt(w0)} → {_fmt(w1)} without CWS"
        return _each(blocks, judge)

    def ablation_rphys(r: Rows) -> tuple[bool | None, str]:
        def judge(b: str) -> tuple[bool, str] | None:
            pairs = [_get(r, b, [sel, "era-norphys"], k)
                     for k in ("success_rate", "collision_rate", "warning_rate", "goal_reach_rate")]
            if any(p is None for p in pairs):
                return None
            change = max(abs(x - y) for x, y in pairs)
            return change < SAME, f"{b}: largest change {change:.4f}"
        return _each(blocks, judge)

    def early_gain(r: Rows) -> tuple[bool | None, str]:
        if sel == "era@ep0":
            return None, "no refined checkpoint"

        def judge(b: str) -> tuple[bool, str] | None:
            vals = _get(r, b, ["era@ep0", sel], "success_rate")
            return None if vals is None else (vals[1] > vals[0], f"{b}: {_fmt(vals[0])} → {_fmt(vals[1])}")
        return _each(blocks, judge)

    def saturation(r: Rows, later_labels: list[str]) -> tuple[bool | None, str]:
        if not later_labels:
            return None, "no checkpoint after the deployed one in this profile"
        a = _v(r, "extreme", sel, "success_rate")
        vs = [_v(r, "extreme", lab, "success_rate") for lab in later_labels]
        if a is None or any(v is None for v in vs):
            return None, "missing rows"
        return all(v <= a for v in vs), f"deployed checkpoint {_fmt(a)}, best later one {_fmt(max(vs))}"

    def faster(a: str, others: list[str], slower: bool) -> Check:
        def judge(r: Rows, b: str) -> tuple[bool, str] | None:
            vals = _get(r, b, [a, *others], "reaction_time_ms")
            if vals is None:
                return None
            ta, ts = vals[0], vals[1:]
            return (all((ta > t) if slower else (ta < t) for t in ts),
                    f"{b}: {_name(a, sel)} {_fmt(ta)} ms vs " + ", ".join(f"{o} {_fmt(t)}" for o, t in zip(others, ts)))
        return lambda r: _each(blocks, lambda b: judge(r, b))

    def fractions(r: Rows) -> tuple[bool | None, str]:
        def judge(fb: tuple[float, str]) -> tuple[bool, str] | None:
            f, b = fb
            vals = _get(r, b, [f"era-{pct(f)}", f"bc-{pct(f)}"], "success_rate")
            return None if vals is None else (vals[1] > vals[0], f"{pct(f)} {b}: BC {_fmt(vals[1])} vs ERA {_fmt(vals[0])}")
        return _each([(f, b) for f in cfg.fractions for b in blocks], judge)

    def bank_grows(r: Rows, labels: list[str]) -> tuple[bool | None, str]:
        sizes = [_v(r, "medium", lab, "bank_size") for lab in labels]
        if len(sizes) < 2 or any(s is None for s in sizes):
            return None, "fewer than two checkpoints"
        return all(b > a for a, b in zip(sizes, sizes[1:])), " → ".join(f"{s:,}" for s in sizes)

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
         lambda r: saturation(r, later), lambda r: saturation(r, [f"era@ep{e}" for e in range(200, 701, 100)])),
        ("ERA decides faster than the MPC.", faster(sel, ["mpc"], slower=False), None),
        ("ERA decides slower than VPF and BC-IL.", faster(sel, ["vpf", "bc"], slower=True), None),
        ("With 25 % and 50 % of the expert data, BC-IL's success rate exceeds ERA's in both blocks.", fractions, None),
        ("The knowledge bank grows at every checkpoint.",
         lambda r: bank_grows(r, [f"era@ep{e}" for e in refinement_checkpoints(cfg)]),
         lambda r: bank_grows(r, [f"era@ep{e}" for e in range(0, 701, 100)])),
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
        out.append(Finding("The local linear latent model explains over 80 % of the latent variance on a held-out "
                           "episode (Fig. 3).", True, None if ev is None else ev > 0.8,
                           f"{paper.FIG3['explained_variance']:.1%}", f"{fig3[-1].parent.name}: {_fmt(ev)}"))
    figs = lay.experiments / "figures" / "figures.json"
    if figs.exists():
        same = load_figures(lay)["fig5_norphys_identical_path"]
        out.append(Finding("ERA and ERA w/o R_phys fly point-for-point identical paths on the Fig. 5 episode.", True,
                           bool(same), "identical", "identical" if same else "different"))
    return out
