"""Run independent tasks in worker processes or on a Ray cluster, in order, with a progress bar.

Every task is self-contained and seeded, and every worker runs with one BLAS / OpenMP thread
(the in-process path too), so results do not depend on the backend, the number of workers or
the order in which tasks finish. The backend is chosen for a block of code with
:func:`use_backend`; the default is a local fork-based process pool.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Callable, Iterable, Iterator, TypeVar

from tqdm import tqdm

from .errors import InputError

T = TypeVar("T")
R = TypeVar("R")

BACKENDS = ("local", "ray")
_backend: dict[str, str | None] = {"name": "local", "address": None}


def resolve_workers(workers: int, tasks: int) -> int:
    """``0`` means every core; never more workers than tasks."""
    n = (os.cpu_count() or 1) if workers == 0 else workers
    return max(1, min(n, tasks))


def _single_threaded() -> None:
    """Worker initialiser: one BLAS / OpenMP thread per process, so workers do not oversubscribe cores."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def _call_single_threaded(fn: Callable[[T], R], task: T) -> R:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return fn(task)


@contextlib.contextmanager
def use_backend(name: str, address: str | None = None) -> Iterator[None]:
    """Run every :func:`parallel_map` inside the block on ``name`` (``local`` or ``ray``).

    ``ray`` connects to the cluster at ``address`` (None: start a local one for the block, and
    stop it after). Tasks read and write files, so on several machines the paths they use must
    lie on a shared file system.
    """
    if name not in BACKENDS:
        raise InputError(f"backend: expected one of {BACKENDS}, got {name!r}")
    started = False
    if name == "ray":
        started = _ray_start(address)
    old = dict(_backend)
    _backend.update(name=name, address=address)
    try:
        yield
    finally:
        _backend.update(old)
        if started:
            import ray

            ray.shutdown()


def _ray_start(address: str | None) -> bool:
    """Connect to (or start) Ray; True if this call started it."""
    try:
        import ray
    except ImportError as e:  # pragma: no cover - ray is in the test extras
        raise InputError("backend ray: Ray is not installed (pip install 'era[ray]')") from e
    if ray.is_initialized():
        return False
    kwargs = {"address": address} if address else {"num_cpus": os.cpu_count() or 1}
    ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False, **kwargs)
    return True


def current_backend() -> str:
    """The backend :func:`parallel_map` uses here: ``local`` or ``ray``."""
    return str(_backend["name"])


def parallel_map(fn: Callable[[T], R], tasks: Iterable[T], workers: int = 0, desc: str = "",
                 progress: bool = True, single_threaded: bool = True, start_method: str = "fork",
                 on_done: Callable[[int, R], None] | None = None) -> list[R]:
    """``[fn(t) for t in tasks]``, spread over processes or Ray workers; results keep the task order.

    ``fn`` and the tasks must be picklable (module-level functions, dataclasses). ``workers``
    bounds the local pool (0: every core); on Ray the cluster decides. ``single_threaded=False``
    is for tasks that set their own thread counts (training runs); on Ray they get two CPUs.
    ``start_method="spawn"`` gives local workers a fresh interpreter (for tasks that use PyTorch
    after the parent has: forking a process whose OpenMP pool is running can hang the child).
    ``on_done(i, result)`` is called in this process as each task finishes, in finishing order
    (e.g. to record a long run's finished parts before the slowest one ends).
    """
    done = on_done or (lambda i, r: None)
    items = list(tasks)
    bar = tqdm(total=len(items), desc=desc, unit="task", disable=not progress, dynamic_ncols=True)
    try:
        if _backend["name"] == "ray":
            return _ray_map(fn, items, bar, single_threaded, done)
        n = resolve_workers(workers, len(items))
        if n == 1:
            out = []
            for i, t in enumerate(items):
                out.append(_call_single_threaded(fn, t) if single_threaded else fn(t))
                done(i, out[-1])
                bar.update()
            return out
        init = _single_threaded if single_threaded else None
        with ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context(start_method), initializer=init) as pool:
            futures = [pool.submit(fn, t) for t in items]
            index = {f: i for i, f in enumerate(futures)}
            for f in as_completed(futures):
                done(index[f], f.result())
                bar.update()
            return [f.result() for f in futures]
    finally:
        bar.close()


def _call(fn: Callable[[T], R], task: T) -> R:
    return fn(task)


def _ray_map(fn: Callable[[T], R], items: list[T], bar: tqdm, single_threaded: bool,
             done: Callable[[int, R], None]) -> list[R]:
    import ray

    if single_threaded:
        remote = ray.remote(num_cpus=1, max_retries=0)(_call_single_threaded)
    else:
        remote = ray.remote(num_cpus=min(2, os.cpu_count() or 1), max_retries=0)(_call)
    refs = [remote.remote(fn, t) for t in items]
    index = {ref: i for i, ref in enumerate(refs)}
    pending = list(refs)
    while pending:
        finished, pending = ray.wait(pending, num_returns=1)
        for ref in finished:
            done(index[ref], ray.get(ref))
        bar.update(len(finished))
    return ray.get(refs)
