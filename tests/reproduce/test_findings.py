"""The paper's findings, checked on the paper's own numbers (each must hold there) and on rows
built to break them."""

import copy

from era.eval.stats import DOES_NOT_HOLD, HOLDS, INCONCLUSIVE
from era.reproduce import paper
from era.reproduce.config import reproduce_profile
from era.reproduce.findings import combine, evaluate_findings


def paper_rows(selected: str):
    """The paper's Table II as our result rows, its Ep. 100 under our deployed label."""
    rows = []
    for block, table in paper.TABLE2.items():
        for label, values in table.items():
            if label.startswith("era@ep") and label not in ("era@ep0", "era@ep100"):
                continue
            name = selected if label == "era@ep100" else label
            rows.append({"method": name, "block": block, **values})
    return rows


def test_every_finding_holds_on_the_paper_own_numbers():
    cfg = reproduce_profile("tiny")  # deployed checkpoint era@ep1, later checkpoint era@ep2
    rows = paper_rows("era@ep1")
    rows += [dict(r, method="era@ep2", success_rate=r["success_rate"] - 0.05,
                  bank_size=(r["bank_size"] or 0) + 10) for r in rows if r["method"] == "era@ep1"]
    for f in evaluate_findings(rows, cfg):
        assert f.paper == HOLDS, f.claim
        assert f.ours == HOLDS, (f.claim, f.evidence)


def test_findings_turn_false_when_the_effect_is_reversed():
    cfg = reproduce_profile("tiny")
    rows = paper_rows("era@ep1")
    broken = copy.deepcopy(rows)
    for r in broken:
        if r["method"] == "era-nocws":  # CWS ablation now helps
            r["success_rate"], r["warning_rate"] = 0.9, 0.05
        if r["method"] == "era-norphys":
            r["success_rate"] += 0.2
    verdict = {f.claim: f.ours for f in evaluate_findings(broken, cfg)}
    assert verdict["Removing CWS lowers the success rate and raises the warning rate in both blocks."] == DOES_NOT_HOLD
    assert all(v == DOES_NOT_HOLD for c, v in verdict.items() if c.startswith("Removing R_phys"))
    # a profile whose deployed checkpoint is the last cannot test saturation
    assert verdict["Later checkpoints do not beat the deployed one on extreme success (saturation)."] is None


def test_verdicts_combine_three_ways():
    assert combine([HOLDS, HOLDS]) == HOLDS
    assert combine([HOLDS, INCONCLUSIVE]) == INCONCLUSIVE
    assert combine([INCONCLUSIVE, DOES_NOT_HOLD]) == DOES_NOT_HOLD
    assert combine([HOLDS, None]) is None


def episode(index, safe, warning, collision, reached=True):
    engaged = safe + warning + collision
    return {"index": index, "seed": index, "steps": 400, "reached": reached, "final_distance": 1.0,
            "engaged_steps": engaged, "safe_steps": safe, "warning_steps": warning, "collision_steps": collision,
            "min_clearance": 0.5, "reaction_time_ms": 0.3, "goal_projection_efficiency": None,
            "excess_path_ratio": None, "mean_jerk": None, "mean_abs_curvature": None, "controller_stats": {}}


def test_our_orderings_are_judged_from_paired_episodes_not_points():
    """ERA ahead of every baseline by a clear margin on 30 paired episodes holds; ahead by a hair
    that the episodes do not support is inconclusive, never 'holds' from the point values."""
    import numpy as np

    cfg = reproduce_profile("tiny")
    sel = "era@ep1"
    rng = np.random.default_rng(0)
    rows, eps = [], []
    for lab, p in ((sel, 0.9), ("bc", 0.5), ("ppo", 0.5), ("mpc", 0.895)):
        safe = [int(rng.binomial(100, p)) for _ in range(30)]
        eps += [{**episode(i, s, 100 - s, 0), "method": lab, "block": "medium"} for i, s in enumerate(safe)]
        rows.append({"method": lab, "block": "medium", "success_rate": sum(safe) / 3000})
    claim = "In the medium block, ERA (deployed checkpoint) has the highest success rate among BC-IL, PPO and MPC."
    ours = {f.claim: f for f in evaluate_findings(rows, cfg, episodes=eps)}[claim]
    points = {f.claim: f for f in evaluate_findings(rows, cfg)}[claim]
    era_rate, mpc_rate = (next(r["success_rate"] for r in rows if r["method"] == m) for m in (sel, "mpc"))
    assert era_rate > mpc_rate and points.ours == HOLDS  # the point values alone would say it holds
    assert ours.ours == INCONCLUSIVE, ours.evidence  # the paired interval of ERA − MPC straddles 0
    rows = [r for r in rows if r["method"] != "mpc"] + [{"method": "mpc", "block": "medium", "success_rate": 0.5}]
    eps = [e for e in eps if e["method"] != "mpc"] + [{**e, "method": "mpc"} for e in eps if e["method"] == "bc"]
    assert {f.claim: f for f in evaluate_findings(rows, cfg, episodes=eps)}[claim].ours == HOLDS
