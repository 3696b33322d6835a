"""A refinement run's training outputs: ``training.csv`` (one row per episode) and the paper's
Fig. 2 (``training_dynamics.png``), rewritten at every checkpoint."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np

from era.artifacts.io import write_text
from era.artifacts.plots import pyplot, save_figure
from era.train.refine.learner import LEVER_COUNTERS, VERIFICATION_RATES

TRAINING_COLUMNS = ("episode", "profile", "difficulty", "steps", "reached", "engaged_steps", "success_rate",
                    "collision_rate", "warning_rate", "r_phys", "j_perf", "bank_size", "appended", "merged",
                    "replaced", "downweighted", "mean_reliability", "psi_max_singular_value")


def write_training_outputs(episodes: list[dict[str, Any]], run: Path) -> None:
    """``training.csv`` and the paper's Fig. 2 (``training_dynamics.png``)."""
    buf = io.StringIO()
    # none for the paper's refinement of the paper's ERA (timings: the log)
    levers = [c for c in (*LEVER_COUNTERS, *VERIFICATION_RATES) if any(c in e for e in episodes)]
    w = csv.DictWriter(buf, fieldnames=[*TRAINING_COLUMNS, *levers], extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(episodes)
    write_text(run / "training.csv", buf.getvalue())
    if not episodes:
        return
    plt = pyplot()

    ep = [e["episode"] for e in episodes]
    val = lambda k: [np.nan if e[k] is None else e[k] for e in episodes]  # noqa: E731
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 3.8))
    lines = a1.plot(ep, val("r_phys"), label="R_phys")
    a1.set_xlabel("refinement episode (count)")
    a1.set_ylabel("R_phys: one-step latent error (latent units²)")
    a1b = a1.twinx()
    lines += a1b.plot(ep, val("j_perf"), color="tab:orange", label="J_perf")
    a1b.set_ylabel("J_perf: mean reward per retrieving step (reward units)")
    a1.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="upper right")
    a1.set_title("online refinement terms")
    for k, c in (("success_rate", "tab:green"), ("collision_rate", "tab:red"), ("warning_rate", "tab:orange")):
        a2.plot(ep, val(k), color=c, label=k.replace("_rate", ""))
    a2.plot(ep, val("difficulty"), color="gray", ls="--", label="difficulty")
    a2.set_xlabel("refinement episode (count)")
    a2.set_ylabel("share of engaged steps; difficulty (0–1)")
    a2.set_ylim(0, 1)
    a2.legend(fontsize=8, loc="upper right")
    for k, c in (("unsafe_proposal_rate", "tab:purple"), ("override_rate", "tab:blue"), ("search_rate", "black")):
        if any(e.get(k) is not None for e in episodes):  # a verifying ERA: how often the check intervened
            a2.plot(ep, [np.nan if e.get(k) is None else e[k] for e in episodes], color=c, ls=":", label=k[:-5])
    a2.set_title("episode rates under the curriculum")
    fig.suptitle("online refinement: training dynamics", fontsize=10)
    fig.tight_layout()
    save_figure(fig, run / "training_dynamics.png", dpi=110)
