"""The ablation's rows (``era ablate``): where each variant's ERA-0 comes from, what it changes, and
the labels its methods carry in the results."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from era.eval.config import AblationConfig
from era.retrieval.config import PAPER_ERA, ERAConfig, VerifyConfig
from era.train.refine_config import IMPROVED_REFINEMENT


@dataclass(frozen=True)
class Variant:
    """One ablation row: where its ERA-0 comes from and what it changes."""

    data: str = "given"
    """``given``: the given ERA-0; ``paper``: pretrained as it was on the paper's gentle expert set
    (``DatasetConfig.paper``); ``vpf`` / ``oracle`` / ``planner``: on a covering data set of that teacher
    (``AblationConfig.dataset``)."""
    era: dict[str, Any] = field(default_factory=dict)
    """ERAConfig fields on top of :data:`era.retrieval.config.PAPER_ERA` (the coverage fallback)."""
    levers: dict[str, Any] = field(default_factory=dict)
    """RefineConfig fields on top of the paper's refinement."""
    what: str = ""
    """One line for the table."""
    refined: bool = True
    """False: the row is its ERA-0 alone (a decision-time lever needs no refinement to be measured)."""
    retrain_rounds: int = 0
    """DAgger rounds on its ERA-0: each flies the last ERA-0, verified, on new data-set episodes, adds the
    decisions the check corrected (labelled with what flew) to the data, and pretrains anew on all of it."""


_PROGRESS = {k: IMPROVED_REFINEMENT[k] for k in ("min_growth_speed", "min_growth_progress", "stall_steps")}
_FALLBACK = {"confidence_fallback": True}
#: The deployed ERA's settings beside the paper's (the gate and the fallback), unverified ...
DEPLOYED_UNVERIFIED: dict[str, Any] = {**{k: getattr(ERAConfig(), k) for k in PAPER_ERA}, "verify": False}
#: ... and verified, with or without the wide search (``ERAConfig``'s defaults).
_VERIFIED = {**DEPLOYED_UNVERIFIED, "verify": True}
_VERIFIED_NOSEARCH = {**_VERIFIED, "verification": VerifyConfig(search=False)}

#: Every row, by name (``AblationConfig.rows`` picks them).
VARIANTS: dict[str, Variant] = {
    "paper": Variant(data="paper", what="the paper's pipeline: its gentle expert data, its refinement (ERA's own "
                                        "safe actions grow the bank)"),
    "data-vpf": Variant(data="vpf", what="+ covering data, VPF teacher (ERA-0 pretrained on it)"),
    "data-oracle": Variant(data="oracle", what="+ covering data, sensing-limited oracle teacher"),
    "progress": Variant(levers=_PROGRESS, what="+ progress-aware growth (no hover / no-progress entries, stalls)"),
    "reliability": Variant(levers={"reliability_gate": IMPROVED_REFINEMENT["reliability_gate"]},
                           what="+ absolute reliability (candidates below the gate never used)"),
    "teacher": Variant(levers={"label": "teacher"}, what="+ teacher label (VPF residual for unsafe windows, DAgger)"),
    "hindsight": Variant(levers={"label": "hindsight"}, what="+ hindsight label (sensing-limited oracle, unsafe windows)"),
    "fallback": Variant(era=_FALLBACK, what="+ coverage fallback (VPF / brake below the confidence threshold)"),
    "improved": Variant(levers=IMPROVED_REFINEMENT, what="era refine --mode improved (hindsight + progress + gate)"),
    "all": Variant(data="oracle", era=_FALLBACK, levers=IMPROVED_REFINEMENT,
                   what="improved + covering oracle data + coverage fallback"),
    "verify": Variant(era=_VERIFIED_NOSEARCH, refined=False,
                      what="the deployed ERA-0, every candidate checked against the event list's forecast (no search: "
                           "the safer of the nominal and a brake when every retrieved candidate collides)"),
    "verify+search": Variant(era=_VERIFIED, refined=False,
                             what="+ the planner's wide search when every retrieved candidate is predicted to collide "
                                  "(the deployed ERA-0)"),
    "verify+corrections": Variant(era=_VERIFIED, levers=IMPROVED_REFINEMENT,
                                  what="+ improved refinement, whose corrections (overridden and searched decisions) "
                                       "become entries and whose overridden proposals lose reliability"),
    "verify+planner-data": Variant(data="planner", era=_VERIFIED, refined=False,
                                   what="verify+search, pretrained on the planner's covering data"),
    "verify+retrain": Variant(era=_VERIFIED, refined=False, retrain_rounds=2,
                              what="verify+search, re-pretrained (encoder, bank, dynamics) on its data plus its own "
                                   "corrections, 2 DAgger rounds"),
    "verify+all": Variant(data="planner", era=_VERIFIED, levers=IMPROVED_REFINEMENT,
                          what="verify+corrections, pretrained on the planner's covering data"),
}

#: The ERA-0s a verification row is read against: the deployed one unverified, and the paper's
#: pipeline on the same checkpoint.
UNVERIFIED_ERA0 = Variant(era=DEPLOYED_UNVERIFIED, what="the deployed ERA-0, unverified")
PAPER_ERA0 = Variant(what="the paper's ERA on the given ERA-0")


def source_data(v: Variant, cfg: AblationConfig) -> str:
    """The variant's data, ``given`` when it is the data the given checkpoint was built from
    (``AblationConfig.given_data``: never pretrained twice)."""
    return "given" if v.data == cfg.given_data else v.data


def source_name(v: Variant, cfg: AblationConfig) -> str:
    """The ERA-0 a variant starts from: its data and ERA settings (``given``, ``oracle+fallback``,
    ``given+fallback+gate+verify+search``, ...)."""
    era = v.era
    flags = [name for name, on in (("fallback", era.get("confidence_fallback")),
                                   ("gate", era.get("reliability_floor", 0.0) > 0), ("verify", era.get("verify"))) if on]
    if era.get("verify") and era.get("verification", VerifyConfig()).search:
        flags.append("search")
    if v.retrain_rounds:
        flags.append(f"retrain{v.retrain_rounds}")
    return "+".join([source_data(v, cfg), *flags])


def baselines(v: Variant) -> tuple[Variant, ...]:
    """The ERA-0s benchmarked beside a row besides its own: a row without refinement is read against
    the unverified deployed ERA-0 and the paper's ERA."""
    return () if v.refined else (UNVERIFIED_ERA0, PAPER_ERA0)


def baseline(v: Variant) -> Variant:
    """The ERA-0 a row's "vs its ERA-0" verdict compares with: its own, or for a row without refinement,
    the unverified deployed ERA-0 (what the decision-time lever adds)."""
    return v if v.refined else UNVERIFIED_ERA0


def row_label(row: str, cfg: AblationConfig) -> str:
    """The results' label a row is read by: its ERA-N, or its ERA-0 for a row without refinement."""
    v = VARIANTS[row]
    return variant_label(row, cfg) if v.refined else era0_label(v, cfg)


def era0_label(v: Variant, cfg: AblationConfig) -> str:
    """The results' label of a variant's ERA-0 (``era-0[SOURCE]``)."""
    return f"era-0[{source_name(v, cfg)}]"


def variant_label(row: str, cfg: AblationConfig) -> str:
    """The results' label of a row's refined ERA-N (``ROW@epN``)."""
    return f"{row}@ep{cfg.refine.episodes}"
