"""Figures: matplotlib on the non-interactive Agg backend, written atomically as PNG files.

Every figure writer takes ``pyplot()`` from here (matplotlib stays a lazy import, so ``import era``
stays light) and hands the finished figure to :func:`save_figure`.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

from era.artifacts.io import atomic_write


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (every figure we draw is a file)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | os.PathLike, dpi: int = 110) -> Path:
    """Render a matplotlib figure to PNG, write it atomically, and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    pyplot().close(fig)
    return atomic_write(path, lambda f: f.write(buf.getvalue()))
