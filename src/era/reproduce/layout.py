"""The run folder of ``era reproduce``: where every model, run, checkpoint and experiment file lives,
and the labels its checkpoints carry in the tables.

The bottom of the package (beside ``config`` and ``stages``): the experiments, the findings and the
report all read paths from here, so none of them imports another to find a file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from era.artifacts.io import read_json
from era.reproduce.config import ReproduceConfig

#: Format name of ``experiments/figures/figures.json`` (what the episode figures showed).
FIGURES_FORMAT = "era-reproduce-figures"


def pct(f: float) -> str:
    """A data fraction as it appears in paths and labels: 0.25 → ``25pct``."""
    return f"{round(100 * f)}pct"


@dataclass(frozen=True)
class Layout:
    """Where every artefact of a run lives."""

    out: Path

    data = property(lambda self: self.out / "data" / "expert.npz")
    era0 = property(lambda self: self.out / "models" / "era0")
    main_run = property(lambda self: self.out / "runs" / "main")
    improved_run = property(lambda self: self.out / "runs" / "improved")  # our improved refinement, beside the paper's
    norphys_run = property(lambda self: self.out / "runs" / "norphys")
    ppo = property(lambda self: self.out / "models" / "ppo")
    experiments = property(lambda self: self.out / "experiments")
    figures_record = property(lambda self: self.out / "experiments" / "figures" / "figures.json")

    def era0_fraction(self, f: float) -> Path:
        return self.out / "models" / f"era0-{pct(f)}"

    def fraction_run(self, f: float) -> Path:
        return self.out / "runs" / pct(f)

    def bc(self, f: float = 1.0) -> Path:
        return self.out / "models" / ("bc" if f == 1.0 else f"bc-{pct(f)}")


def refinement_checkpoints(cfg: ReproduceConfig) -> list[int]:
    """The main run's checkpoints (episodes): every ``save_every`` up to ``refine.episodes``, Ep. 0 included."""
    return list(range(0, cfg.refine.episodes + 1, cfg.refine.save_every))


def selected_label(cfg: ReproduceConfig) -> str:
    """The row label of the deployed checkpoint (the ablation checkpoint, paper: Ep. 100)."""
    return f"era@ep{cfg.ablation_episodes}"


def improved_label(cfg: ReproduceConfig) -> str:
    """The row label of our refinement's checkpoint (``era refine --mode improved``), after
    as many episodes as the deployed one."""
    return f"era+@ep{cfg.ablation_episodes}"


def verified_label(cfg: ReproduceConfig) -> str:
    """The row label of the deployed checkpoint flown with every candidate checked against the event
    list's forecast (``era-verified``): the paper's ERA and ours, side by side, on one checkpoint."""
    return f"era-verified@ep{cfg.ablation_episodes}"


def load_figures(lay: Layout) -> dict[str, Any]:
    """What the episode figures recorded (their episodes, whether the Fig. 5 paths coincide)."""
    return read_json(lay.figures_record, FIGURES_FORMAT, 1, "figure record")
