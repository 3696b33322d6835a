"""The paper's findings, checked on the paper's own numbers (each must hold there) and on rows
built to break them."""

import copy

from era.config import reproduce_profile
from era.reproduce import paper
from era.reproduce.findings import evaluate_findings


def paper_rows(selected: str):
    """The paper's Table II as our result rows, its Ep. 100 under our deployed label."""
    rows = []
    for block, table in paper.TABLE2.items():
        for label, values in table.items():
            if label.startswith("era@ep") and label not in ("era@ep0", "era@ep100"):
                continue
            name = selected if label == "era@ep100" else label
            rows.append({"method": name, "difficulty": block, **values})
    return rows


def test_every_finding_holds_on_the_paper_own_numbers():
    cfg = reproduce_profile("tiny")  # deployed checkpoint era@ep1, later checkpoint era@ep2
    rows = paper_rows("era@ep1")
    rows += [dict(r, method="era@ep2", success_rate=r["success_rate"] - 0.05,
                  bank_size=(r["bank_size"] or 0) + 10) for r in rows if r["method"] == "era@ep1"]
    for f in evaluate_findings(rows, cfg):
        assert f.paper is True, f.claim
        assert f.ours is True, (f.claim, f.evidence)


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
    assert verdict["Removing CWS lowers the success rate and raises the warning rate in both blocks."] is False
    assert not any(v for c, v in verdict.items() if c.startswith("Removing R_phys"))
    # a profile whose deployed checkpoint is the last cannot test saturation
    assert verdict["Later checkpoints do not beat the deployed one on extreme success (saturation)."] is None
