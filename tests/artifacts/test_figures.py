"""Every PNG the project writes: labelled axes with units, a legend where there is more than one
series, and a title. Each figure is checked as it is saved (``Figure.savefig`` is watched)."""

from __future__ import annotations

import numpy as np
import pytest

#: Axis labels that name categories, not quantities (no unit to give).
CATEGORICAL = {"method"}


def figure_problems(fig) -> list[str]:
    """What a figure lacks, or nothing."""
    out = []
    sup = fig._suptitle.get_text() if getattr(fig, "_suptitle", None) is not None else ""
    legend = bool(fig.legends) or any(ax.get_legend() is not None for ax in fig.axes)
    for ax in fig.axes:
        if not ax.get_visible() or not ax.has_data():
            continue
        twins = [a for a in fig.axes if a is not ax and a.bbox.bounds == ax.bbox.bounds]
        group = [ax, *twins]
        names = ["x", "y"] + (["z"] if hasattr(ax, "get_zlabel") else [])
        for axis in names:
            labels = [getattr(a, f"get_{axis}label")() for a in group]
            shared = [getattr(a, f"get_shared_{axis}_axes")().get_siblings(a) for a in group] if axis != "z" else []
            labels += [getattr(s, f"get_{axis}label")() for sib in shared for s in sib]
            label = next((lb for lb in labels if lb), "")
            if not label:
                out.append(f"axes {ax.get_title()!r}: no {axis} label")
            elif "(" not in label and label not in CATEGORICAL:
                out.append(f"axes {ax.get_title()!r}: {axis} label {label!r} gives no unit")
        labelled = [h for a in group for h in a.get_legend_handles_labels()[1]]
        if len(labelled) > 1 and not legend:
            out.append(f"axes {ax.get_title()!r}: {len(labelled)} series and no legend")
    if not (sup or any(ax.get_title() for ax in fig.axes)):
        out.append("no title")
    return out


@pytest.fixture()
def watched(monkeypatch):
    """Every figure saved while the test runs, each checked."""
    from matplotlib.figure import Figure

    seen: list[tuple[str, list[str]]] = []
    original = Figure.savefig

    def savefig(self, *args, **kwargs):
        seen.append((str(args[0]) if args and isinstance(args[0], str) else self.get_suptitle() or "figure",
                     figure_problems(self)))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return seen


def _assert_clean(seen, n):
    assert len(seen) >= n, seen
    bad = [(name, p) for name, p in seen if p]
    assert not bad, bad


def test_training_and_report_figures(watched, tmp_path):
    from era.eval.perf.soak import plot_soak
    from era.eval.validate import Validation, plot_validation
    from era.train.ppo import write_learning_curve
    from era.train.pretrain import write_loss_curves
    from era.train.refine.outputs import TRAINING_COLUMNS, write_training_outputs

    history = [{"epoch": e, **{f"{s}_{k}": 1.0 / e for s in ("train", "heldout") for k in ("loss", "metric", "imitation")}}
               for e in range(1, 4)]
    write_loss_curves(history, tmp_path)
    t = np.arange(20)
    plot_validation(Validation(20, 15, 0.1, 0.5, 0.8, np.full(20, 0.1), np.linspace(2, 0, 20), -np.ones(20), 0.9),
                    tmp_path / "validate.png")
    rows = [{c: (0.5 if c not in ("profile",) else "easy") for c in TRAINING_COLUMNS} | {"episode": i} for i in range(3)]
    write_training_outputs(rows, tmp_path)
    plot_soak([{"episode": i, "rss_mb": 100.0 + i, "log_mb": 1.0 * i, "bank_size": 1000, "tombstones": i,
                "decision_ms_p50": 0.2, "decision_ms_p99": 0.5} for i in range(4)], tmp_path / "soak.png")
    write_learning_curve([{"timesteps": int(s), "train_episode_reward": 1.0, "eval_reward": 2.0,
                           "eval_success_rate": 0.5, "eval_goal_reach_rate": 0.4, "difficulty": 0.3} for s in t[:3]],
                         tmp_path)
    _assert_clean(watched, 5)


def test_benchmark_scale_and_reproduction_figures(watched, tmp_path, tiny_checkpoint):
    from era.cli.main import main
    from era.controllers.registry import make_controller
    from era.eval.config import BenchConfig
    from era.eval.perf.scale import plot_scale
    from era.eval.protocol import make_episode
    from era.reproduce.figures import plot_bank_scaling, plot_distances, plot_quality_boxes, plot_trajectories
    from era.world.rollout import run_episode

    assert main(["bench", "--methods", "vpf,era", "--checkpoint", str(tiny_checkpoint[0]), "--blocks", "medium",
                 "--episodes", "1", "--max-steps", "30", "--workers", "1", "--quiet", "--out", str(tmp_path / "b")]) == 0
    plot_scale([{"backend": b, "bank_size": n, "mean_ms": 0.1 * n / 1000, "payload_mb": n / 1e4}
                for b in ("exact", "hnsw") for n in (1000, 3000)], tmp_path / "scale.png")
    plot_bank_scaling([{"block": "medium", "bank_size": n, "success_rate": 0.9, "avg_steps": 300.0,
                        "reaction_time_ms": 0.2, "refinement_episodes": i} for i, n in enumerate((100, 200))],
                      tmp_path / "fig4.png")
    recs = {}
    for m in ("vpf", "era"):
        world, seed, kw = make_episode(BenchConfig(max_steps=40), "medium", 0)
        recs[m] = run_episode(world, make_controller(m, checkpoint=str(tiny_checkpoint[0])), seed, **kw)
    plot_trajectories(recs, tmp_path / "fig5.png", "medium episode 0")
    plot_distances(recs, tmp_path / "fig6.png", "medium episode 0")
    eps = [{"method": m, "block": "medium", "reached": True, "goal_projection_efficiency": 0.9, "excess_path_ratio": 0.1,
            "mean_jerk": 3.0, "mean_abs_curvature": 0.2} for m in ("vpf", "era")]
    plot_quality_boxes(eps, ["vpf", "era"], "medium", tmp_path / "fig8.png")
    _assert_clean(watched, 6)


def test_explain_figure(watched, tmp_path, tiny_checkpoint):
    from era.cli.main import main

    assert main(["explain", "--checkpoint", str(tiny_checkpoint[0]), "--max-steps", "120", "--out", str(tmp_path)]) == 0
    _assert_clean(watched, 1)


def test_the_checker_catches_a_bare_figure():
    from era.artifacts.plots import pyplot

    plt = pyplot()
    fig, ax = plt.subplots()
    ax.plot([0, 1], label="a")
    ax.plot([1, 0], label="b")
    ax.set_xlabel("step")
    problems = figure_problems(fig)
    plt.close(fig)
    assert any("no y label" in p for p in problems) and any("no unit" in p for p in problems)
    assert any("legend" in p for p in problems) and "no title" in problems
