"""Where tasks run does not change what they compute."""

import pytest

from era.errors import InputError
from era.eval.config import BenchConfig
from era.eval.protocol import MethodSpec, run_methods
from era.parallel import current_backend, parallel_map, use_backend

TIMING = {"reaction_time_ms"}


def without_timing(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def test_local_pool_and_in_process_runs_agree(tiny_checkpoint):
    specs = [MethodSpec("era", "era", {"checkpoint": str(tiny_checkpoint[0])}), MethodSpec("vpf", "vpf")]
    one = run_methods(specs, BenchConfig(episodes=2, max_steps=80, workers=1), progress=False)
    two = run_methods(specs, BenchConfig(episodes=2, max_steps=80, workers=2), progress=False)
    assert without_timing(one.rows) == without_timing(two.rows)


@pytest.mark.xdist_group("ray-and-reproduction")
def test_ray_gives_the_same_rows_as_the_local_pool(tiny_checkpoint):
    pytest.importorskip("ray")
    specs = [MethodSpec("era@ep0", "era", {"checkpoint": str(tiny_checkpoint[0])}), MethodSpec("vpf", "vpf")]
    cfg = BenchConfig(episodes=2, max_steps=80)
    local = run_methods(specs, cfg, progress=False)
    with use_backend("ray"):  # starts Ray locally for the block and stops it after
        assert current_backend() == "ray"
        assert parallel_map(abs, [-1, 2, -3], progress=False) == [1, 2, 3]  # workers import only the library
        remote = run_methods(specs, cfg, progress=False)
    assert current_backend() == "local"
    import ray

    assert not ray.is_initialized()
    assert without_timing(remote.rows) == without_timing(local.rows)
    assert [e["steps"] for e in remote.episodes] == [e["steps"] for e in local.episodes]


def test_unknown_backends_are_refused():
    with pytest.raises(InputError, match="backend"):
        with use_backend("dask"):
            pass


def test_each_result_is_reported_as_its_task_finishes():
    for workers in (1, 2):
        got = []
        out = parallel_map(abs, [-3, 1, -2], workers=workers, progress=False, on_done=lambda i, r: got.append((i, r)))
        assert out == [3, 1, 2] and sorted(got) == [(0, 3), (1, 1), (2, 2)]


def _write_after_reading(task):
    """Wait ``delay`` s, refuse to run if ``reads`` is missing, then write ``writes``."""
    import time
    from pathlib import Path

    reads, writes, delay = task
    time.sleep(delay)
    if reads and not Path(reads).exists():
        raise FileNotFoundError(reads)
    Path(writes).write_text("done")
    return writes


def test_a_task_starts_only_after_the_tasks_it_needs(tmp_path):
    a, b, c = (str(tmp_path / n) for n in "abc")
    # c reads a; on two workers, b frees a worker long before a finishes
    tasks = [(None, a, 0.6), (None, b, 0.0), (a, c, 0.0)]
    finished = []
    out = parallel_map(_write_after_reading, tasks, workers=2, progress=False, after=[(), (), (0,)],
                       on_done=lambda i, r: finished.append(i))
    assert out == [a, b, c] and finished.index(0) < finished.index(2)
    a1, b1, c1 = (str(tmp_path / f"{n}1") for n in "abc")  # fresh files: c1 must find a1 written by then
    in_order = [(None, a1, 0.0), (None, b1, 0.0), (a1, c1, 0.0)]
    assert parallel_map(_write_after_reading, in_order, workers=1, progress=False, after=[(), (), (0,)]) == [a1, b1, c1]
    with pytest.raises(InputError, match="earlier tasks"):
        parallel_map(abs, [1, 2], progress=False, after=[(1,), ()])
    with pytest.raises(InputError, match="2 entries for 3 tasks"):
        parallel_map(abs, [1, 2, 3], progress=False, after=[(), ()])


def test_derived_seeds_depend_on_every_byte_of_a_key():
    from era.seeding import derive_seed

    assert derive_seed(0, "era@ep0") != derive_seed(0, "era@ep100")
    assert derive_seed(0, "dataset/medium", 3) != derive_seed(0, "dataset/extreme", 3)
    assert derive_seed(0, "fork", 1) != derive_seed(0, "fork-dense", 1)
    assert derive_seed(5, "medium", 2) == derive_seed(5, "medium", 2)
