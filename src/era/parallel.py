"""Run tasks in worker processes or on a Ray cluster, with a progress bar; a task may wait for earlier ones.

Every task is self-contained and seeded, and every worker runs with one BLAS / OpenMP thread
(the in-process path too), so results do not depend on the backend, the number of workers or
the order in which tasks finish. The backend is chosen for a block of code with
:func:`use_backend`; the default is a local fork-based process pool.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Callable, Iterable, Iterator, Sequence, TypeVar

from tqdm import tqdm

from era.errors import InputError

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
                 on_done: Callable[[int, R], None] | None = None,
                 after: Sequence[Sequence[int]] | None = None) -> list[R]:
    """``[fn(t) for t in tasks]``, spread over processes or Ray workers; results keep the task order.

    ``fn`` and the tasks must be picklable (module-level functions, dataclasses). ``workers``
    bounds the local pool (0: every core); on Ray the cluster decides. ``single_threaded=False``
    is for tasks that set their own thread counts (training runs); on Ray they get two CPUs.
    ``start_method="spawn"`` gives local workers a fresh interpreter (for tasks that use PyTorch
    after the parent has: forking a process whose OpenMP pool is running can hang the child).
    ``on_done(i, result)`` is called in this process as each task finishes, in finishing order
    (e.g. to record a long run's finished parts before the slowest one ends). ``after[i]`` lists
    earlier tasks that must finish before task ``i`` starts (it reads what they write); tasks
    start in list order as soon as what they need is done.
    """
    done = on_done or (lambda i, r: None)
    items = list(tasks)
    needs = _check_after(after, len(items))
    bar = tqdm(total=len(items), desc=desc, unit="task", disable=not progress, dynamic_ncols=True)
    try:
        if _backend["name"] == "ray":
            return _ray_map(fn, items, needs, bar, single_threaded, done)
        n = resolve_workers(workers, len(items))
        if n == 1:  # list order satisfies every ``after``
            out = []
            for i, t in enumerate(items):
                out.append(_call_single_threaded(fn, t) if single_threaded else fn(t))
                done(i, out[-1])
                bar.update()
            return out
        init = _single_threaded if single_threaded else None
        with ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context(start_method), initializer=init) as pool:
            return _run_when_ready(lambda i: pool.submit(fn, items[i]), needs, _wait_futures, bar, done)
    finally:
        bar.close()


def _check_after(after: Sequence[Sequence[int]] | None, n: int) -> list[tuple[int, ...]]:
    if after is None:
        return [()] * n
    if len(after) != n:
        raise InputError(f"after: {len(after)} entries for {n} tasks")
    for i, deps in enumerate(after):
        if any(not 0 <= j < i for j in deps):
            raise InputError(f"after[{i}]: {list(deps)}; a task can only wait for earlier tasks")
    return [tuple(deps) for deps in after]


def _run_when_ready(submit: Callable[[int], object], needs: list[tuple[int, ...]],
                    wait_any: Callable[[list[object]], tuple[list[object], Callable[[object], R]]],
                    bar: tqdm, done: Callable[[int, R], None]) -> list[R]:
    """Submit each task once what it needs has finished; collect results as they come."""
    results: dict[int, R] = {}
    running: dict[object, int] = {}
    waiting = list(range(len(needs)))
    while waiting or running:
        still = []
        for i in waiting:
            if all(j in results for j in needs[i]):
                running[submit(i)] = i
            else:
                still.append(i)
        waiting = still
        finished, get = wait_any(list(running))
        for handle in finished:
            i = running.pop(handle)
            results[i] = get(handle)
            done(i, results[i])
            bar.update()
    return [results[i] for i in range(len(needs))]


def _wait_futures(futures: list[Future]) -> tuple[list[Future], Callable[[Future], R]]:
    finished, _ = wait(futures, return_when=FIRST_COMPLETED)
    return sorted(finished, key=futures.index), Future.result


def _call(fn: Callable[[T], R], task: T) -> R:
    return fn(task)


def _ray_map(fn: Callable[[T], R], items: list[T], needs: list[tuple[int, ...]], bar: tqdm, single_threaded: bool,
             done: Callable[[int, R], None]) -> list[R]:
    import ray

    if single_threaded:
        remote = ray.remote(num_cpus=1, max_retries=0)(_call_single_threaded)
    else:
        remote = ray.remote(num_cpus=min(2, os.cpu_count() or 1), max_retries=0)(_call)

    def wait_any(refs: list) -> tuple[list, Callable]:
        finished, _ = ray.wait(refs, num_returns=1)
        return finished, ray.get

    return _run_when_ready(lambda i: remote.remote(fn, items[i]), needs, wait_any, bar, done)
