"""The ablation's rows (``era ablate``): where each variant's ERA-0 comes from, what it changes, and
the labels its methods carry in the results."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from era.eval.config import AblationConfig
from era.train.refine_config import IMPROVED_REFINEMENT


@dataclass(frozen=True)
class Variant:
    """One ablation row: where its ERA-0 comes from and what it changes."""

    data: str = "given"
    """``given``: the given ERA-0; ``paper``: pretrained as it was on the paper's gentle expert set
    (``DatasetConfig.paper``); ``vpf`` / ``oracle``: on a covering data set of that teacher
    (``AblationConfig.dataset``)."""
    era: dict[str, Any] = field(default_factory=dict)
    """ERAConfig fields on top of :data:`era.retrieval.config.PAPER_ERA` (the coverage fallback)."""
    levers: dict[str, Any] = field(default_factory=dict)
    """RefineConfig fields on top of the paper's refinement."""
    what: str = ""
    """One line for the table."""


_PROGRESS = {k: IMPROVED_REFINEMENT[k] for k in ("min_growth_speed", "min_growth_progress", "stall_steps")}
_FALLBACK = {"confidence_fallback": True}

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
}


def source_data(v: Variant, cfg: AblationConfig) -> str:
    """The variant's data, ``given`` when it is the data the given checkpoint was built from
    (``AblationConfig.given_data``: never pretrained twice)."""
    return "given" if v.data == cfg.given_data else v.data


def source_name(v: Variant, cfg: AblationConfig) -> str:
    """The ERA-0 a variant starts from: its data and ERA settings (``given``, ``oracle+fallback``, ...)."""
    return source_data(v, cfg) + ("+fallback" if v.era.get("confidence_fallback") else "")


def era0_label(v: Variant, cfg: AblationConfig) -> str:
    """The results' label of a variant's ERA-0 (``era-0[SOURCE]``)."""
    return f"era-0[{source_name(v, cfg)}]"


def variant_label(row: str, cfg: AblationConfig) -> str:
    """The results' label of a row's refined ERA-N (``ROW@epN``)."""
    return f"{row}@ep{cfg.refine.episodes}"
