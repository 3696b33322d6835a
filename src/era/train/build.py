"""ERA-0 from a demonstration set, written to disk: the one sequence ``era pretrain``, ``era demo`` and
``era reproduce`` share (load the data, build the checkpoint, save it, its loss curves and its report)."""

from __future__ import annotations

import os

from era.retrieval import checkpoint
from era.retrieval.checkpoint import Checkpoint
from era.retrieval.config import PretrainConfig
from era.train import dataset
from era.train.dataset import ExpertDataset
from era.train.pretrain import PretrainResult, build_checkpoint, write_loss_curves, write_report


def build_and_save(data: ExpertDataset | str | os.PathLike, out: str | os.PathLike, cfg: PretrainConfig | None = None,
                   progress: bool = True, fraction: float = 1.0) -> tuple[Checkpoint, PretrainResult]:
    """Pretrain on ``data`` (a data set, or the file ``era dataset`` wrote) and write the checkpoint to
    ``out`` with ``pretrain_losses.csv/.png`` and ``pretrain_report.json`` beside it.

    ``fraction`` keeps a seeded share of the episodes (:func:`era.train.pretrain.build_checkpoint`).
    """
    ds = data if isinstance(data, ExpertDataset) else dataset.load(data)
    ckpt, result = build_checkpoint(ds, cfg, progress=progress, fraction=fraction)
    checkpoint.save(ckpt, out)
    write_loss_curves(result.history, out)
    write_report(result.report, out)
    return ckpt, result
