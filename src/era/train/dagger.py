"""DAgger on a verified ERA: fly it, keep the decisions its forecast check corrected (labelled with
the command that flew), pretrain anew on the data so far plus those corrections, and repeat.

The labels depend only on what ERA sees (the event list's forecast), and the states are ERA's own:
each round's checkpoint proposes what the previous one's check had to correct. ``era demo`` and the
ablation's ``verify+retrain`` row both run their rounds through :func:`dagger`.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from era.artifacts.io import read_manifest
from era.errors import InputError
from era.retrieval import checkpoint
from era.retrieval.config import PretrainConfig
from era.train import dataset
from era.train.config import DatasetConfig


@dataclass(frozen=True)
class DaggerRound:
    """One round: the corrections it collected, how many, and the checkpoint pretrained with them."""

    round: int
    corrections: Path
    pairs: int
    checkpoint: Path
    bank_size: int


def dagger(start: str | Path, data: Sequence[str | Path], rounds: int, collect: DatasetConfig, *,
           corrections_path: Callable[[int], Path], checkpoint_path: Callable[[int], Path],
           build: Callable[[tuple[Path, ...], Path], int], workers: int | None = None, progress: bool = True,
           log: Callable[[str], None] = print) -> list[DaggerRound]:
    """Run ``rounds`` DAgger rounds from the checkpoint ``start`` (pretrained on ``data``).

    Round r flies the last checkpoint (verified) on ``collect``'s episodes under seed ``collect.seed + r``
    and writes the decisions its check corrected to ``corrections_path(r)``; ``build(data_sets, out)``
    then pretrains ``checkpoint_path(r)`` on ``data`` plus every round's corrections so far and returns
    its bank size. A round whose files exist is read back, not redone, so an interrupted run resumes.
    """
    if rounds < 1:
        raise InputError(f"rounds must be >= 1, got {rounds}")
    if not data:
        raise InputError("data: the data sets the start checkpoint was pretrained on, got none")
    sets = [Path(p) for p in data]
    prev, done = Path(start), []
    for r in range(1, rounds + 1):
        corrections, path = corrections_path(r), checkpoint_path(r)
        if corrections.is_file():
            pairs = len(dataset.load(corrections))
        else:
            tic = time.perf_counter()
            config = replace(collect, teacher="era", teacher_checkpoint=str(prev), episode_rule="corrections",
                             seed=collect.seed + r)
            ds = dataset.generate(config, workers=workers, progress=progress)
            corrections.parent.mkdir(parents=True, exist_ok=True)
            dataset.save(ds, corrections)
            pairs = len(ds)
            log(f"round {r}: {pairs} corrections in {time.perf_counter() - tic:.0f} s")
        sets.append(corrections)
        if (path / "manifest.json").is_file():
            size = int(read_manifest(path, checkpoint.FORMAT, checkpoint.VERSION, "checkpoint")["bank_size"])
        else:
            tic = time.perf_counter()
            size = build(tuple(sets), path)
            log(f"round {r}: pretrained on {len(sets)} data sets, bank {size} in {time.perf_counter() - tic:.0f} s")
        done.append(DaggerRound(r, corrections, pairs, path, size))
        prev = path
    return done


def pretrain_on(data: tuple[Path, ...], out: Path, cfg: PretrainConfig, progress: bool = True) -> int:
    """Pretrain anew on several data sets together and write the checkpoint (with its loss curves and
    report) to ``out``; returns its bank size."""
    from era.train.build import build_and_save

    ckpt, _ = build_and_save(dataset.merge([dataset.load(p) for p in data]), out, cfg, progress=progress)
    return len(ckpt.bank)


def in_fresh_process(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` in a spawned interpreter. PyTorch first used in a process that has already forked
    worker pools and run FAISS's OpenMP can crash; pretraining between rounds of collection runs this way."""
    with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()
