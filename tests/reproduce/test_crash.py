"""SIGKILL at random moments: a re-run completes with the results of an uninterrupted run, and
no partial file is ever read. (`era refine` is killed and resumed in tests/test_refine.py.)"""

import json
import os
import random
import signal
import subprocess
import sys

import numpy as np
import pytest

from era.train import dataset


def start(*args):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "era.cli", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, env=env, start_new_session=True)


def kill_after(proc, seconds):
    """SIGKILL the command and its workers after ``seconds`` (unless it finished)."""
    try:
        proc.wait(timeout=seconds)
        return False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        return True


def run(*args):
    proc = start(*args)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err.decode()[-2000:]


def test_killed_dataset_leaves_nothing_half_written_and_a_rerun_matches(tmp_path):
    args = ["dataset", "--episodes", "4", "--seed", "7", "--workers", "2", "--quiet"]
    ref = tmp_path / "ref.npz"
    run(*args, "--out", str(ref))
    expected = dataset.load(ref)
    rng = random.Random(0)
    for i in range(3):
        out = tmp_path / f"killed{i}.npz"
        kill_after(start(*args, "--out", str(out)), rng.uniform(0.5, 4.0))
        force = []
        if out.exists():  # it appears only by an atomic rename at the very end: whole or not at all
            np.testing.assert_array_equal(dataset.load(out).action, expected.action)
            force = ["--force"]  # the killed run had finished its file: replacing it takes --force
        run(*args, "--out", str(out), *force)
        got = dataset.load(out)
        np.testing.assert_array_equal(got.action, expected.action)
        np.testing.assert_array_equal(got.events, expected.events)
        np.testing.assert_array_equal(got.offsets, expected.offsets)


@pytest.mark.xdist_group("ray-and-reproduction")
def test_killed_reproduce_resumes_to_the_rows_of_an_uninterrupted_run(tiny_reproduction, tmp_path):
    args = ["reproduce", "--profile", "tiny", "--only", "table2", "--quiet"]  # the reference's stages
    ref = tiny_reproduction
    out = tmp_path / "killed"
    rng = random.Random(1)
    for _ in range(2):  # two kills at random moments, then a run to the end
        kill_after(start(*args, "--out", str(out)), rng.uniform(3.0, 14.0))
    run(*args, "--out", str(out))

    def rows(root):
        data = json.loads((root / "experiments" / "table2" / "results.json").read_text())
        return [{k: v for k, v in r.items() if k != "reaction_time_ms"} for r in data["rows"]]

    assert rows(out) == rows(ref)
    for ckpt in ("models/era0", "runs/main/ep002", "runs/norphys/ep001"):
        a, b = (json.loads((root / ckpt / "manifest.json").read_text())["files"] for root in (ref, out))
        assert a == b, ckpt
    assert (out / "stages" / "table2.json").is_file()  # it ran to the end (the report after a resume: test_reproduce)
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]  # the re-run swept the killed writes' leftovers
