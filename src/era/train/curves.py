"""Per-epoch training curves (``STEM.csv`` and ``STEM.png``, train against held-out), for every
stage that trains by epochs: encoder pretraining and behaviour cloning."""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

from era.artifacts.io import write_text
from era.artifacts.plots import pyplot, save_figure


def write_curves(history: list[dict[str, float]], out_dir: str | os.PathLike, stem: str,
                 keys: tuple[str, ...], titles: tuple[str, ...] | None = None) -> tuple[Path, Path]:
    """``STEM.csv`` and ``STEM.png``: train and held-out curves of ``keys`` per epoch."""
    plt = pyplot()

    out = Path(out_dir)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(history[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(history)
    csv_path = write_text(out / f"{stem}.csv", buf.getvalue())
    epochs = [h["epoch"] for h in history]
    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.4), squeeze=False)
    for ax, key, title in zip(axes[0], keys, titles or keys):
        ax.plot(epochs, [h[f"train_{key}"] for h in history], label="train")
        ax.plot(epochs, [h[f"heldout_{key}"] for h in history], label="held-out")
        ax.set_title(title)
        ax.set_xlabel("epoch (passes over the training pairs)")
        ax.set_ylabel(f"{title} (log scale)")
        ax.set_yscale("log")
        ax.legend()
    fig.suptitle(f"{stem.replace('_', ' ')}: train and held-out", fontsize=10)
    fig.tight_layout()
    png_path = save_figure(fig, out / f"{stem}.png", dpi=110)
    return csv_path, png_path
