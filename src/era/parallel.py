"""Run independent tasks in worker processes, in order, with a progress bar."""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Callable, Iterable, TypeVar

from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")


def resolve_workers(workers: int, tasks: int) -> int:
    """``0`` means every core; never more workers than tasks."""
    n = (os.cpu_count() or 1) if workers == 0 else workers
    return max(1, min(n, tasks))


def _single_threaded() -> None:
    """Worker initialiser: one BLAS / OpenMP thread per process, so workers do not oversubscribe cores."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def parallel_map(fn: Callable[[T], R], tasks: Iterable[T], workers: int = 0, desc: str = "",
                 progress: bool = True) -> list[R]:
    """``[fn(t) for t in tasks]``, spread over processes (fork); results keep the task order."""
    items = list(tasks)
    n = resolve_workers(workers, len(items))
    bar = tqdm(total=len(items), desc=desc, unit="task", disable=not progress, dynamic_ncols=True)
    try:
        if n == 1:
            out = []
            for t in items:
                out.append(fn(t))
                bar.update()
            return out
        with ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("fork"), initializer=_single_threaded) as pool:
            futures = [pool.submit(fn, t) for t in items]
            for f in futures:
                f.add_done_callback(lambda _: bar.update())
            return [f.result() for f in futures]
    finally:
        bar.close()
