"""One `era reproduce` per folder, shown with real processes: a second one is refused naming the
owner's pid, a lock left by a killed owner is taken over (and said), and opening a folder never
deletes a temporary that a live process is still writing."""

import json
import os
import signal
import subprocess
import sys

import pytest

from era.artifacts.io import atomic_write
from era.artifacts.lock import LOCK_NAME
from era.cli.main import main
from era.errors import InputError
from era.reproduce.config import reproduce_profile
from era.reproduce.pipeline import reproduce
from era.reproduce.stages import StageStore

TINY = reproduce_profile("tiny")

#: A process with a write in flight in FOLDER (``models/slow.bin``, finished by the line it reads on
#: stdin), holding the folder as `era reproduce` does when ``--own`` is given.
WRITER = """
import contextlib, sys
from era.artifacts.io import atomic_write
from era.reproduce.config import reproduce_profile
from era.reproduce.stages import StageStore

folder = sys.argv[1]
store = StageStore.open(folder, reproduce_profile("tiny")) if "--own" in sys.argv else contextlib.nullcontext()
with store:
    def write(f):
        print("writing", flush=True)
        f.write(sys.stdin.readline().encode())
    atomic_write(folder + "/models/slow.bin", write)
"""


def start_writer(folder, *flags):
    """Start a WRITER and wait until its temporary is in the folder."""
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(folder), *flags], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "writing\n"
    return proc


def finish(proc, line="done"):
    proc.communicate(line + "\n", timeout=30)
    assert proc.returncode == 0


def temporaries(folder):
    return sorted(p.name for p in folder.rglob(".*.tmp"))


def test_a_second_process_is_refused_while_the_owner_runs_and_welcome_once_it_ends(tmp_path, capsys):
    out = tmp_path / "run"
    owner = start_writer(out, "--own")
    in_flight = temporaries(out)
    assert json.loads((out / LOCK_NAME).read_text())["pid"] == owner.pid
    assert in_flight == [n for n in in_flight if f".pid{owner.pid}." in n] and in_flight

    # `era reproduce` on the same folder: one line naming the owner, a non-zero exit, nothing touched
    assert main(["reproduce", "--profile", "tiny", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"in use by another era reproduce (pid {owner.pid} on " in err
    with pytest.raises(InputError, match=f"pid {owner.pid}"):
        StageStore.open(out, TINY)
    assert temporaries(out) == in_flight

    # --report-only takes no lock: it reads the run beside its owner (this one has no Table II yet)
    with pytest.raises(InputError, match="not finished Table II"):
        reproduce(TINY, out, report_only=True)

    finish(owner)  # the owner's write lands, and its exit releases the folder
    assert (out / "models" / "slow.bin").read_text() == "done\n" and not (out / LOCK_NAME).exists()
    with StageStore.open(out, TINY) as store:
        assert json.loads((out / LOCK_NAME).read_text())["pid"] == os.getpid()
        store.run("data", lambda: {"pairs": 0})
    assert not (out / LOCK_NAME).exists() and "took over" not in capsys.readouterr().out


def test_a_lock_left_by_a_killed_owner_is_taken_over_and_said(tmp_path, capsys):
    out = tmp_path / "run"
    owner = start_writer(out, "--own")
    owner.kill()  # SIGKILL: no cleanup, the lock file and the temporary stay behind
    owner.wait()
    assert owner.returncode == -signal.SIGKILL
    assert json.loads((out / LOCK_NAME).read_text())["pid"] == owner.pid and temporaries(out)

    with StageStore.open(out, TINY):
        said = capsys.readouterr().out
        assert f"took over the lock left by pid {owner.pid} on " in said and said.count("\n") == 1
        assert temporaries(out) == []  # the dead writer's temporary is swept
    assert not (out / LOCK_NAME).exists()


def test_opening_a_folder_sweeps_only_what_dead_writers_left(tmp_path):
    out = tmp_path / "run"
    StageStore.open(out, TINY).close()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    leftovers = [f".a.npz.pid{int(dead.stdout)}.x1y2z3w4.tmp", ".b.json.k9j8h7g6.tmp"]  # a dead pid's, an older ERA's
    for name in leftovers:
        (out / name).write_text("half written")
    writer = start_writer(out)  # a live process that does not own the folder (a worker, say) writes into it
    live = [n for n in temporaries(out) if f".pid{writer.pid}." in n]

    StageStore.open(out, TINY).close()
    assert temporaries(out) == live  # the live write survives, the leftovers are gone
    finish(writer, "whole")
    assert (out / "models" / "slow.bin").read_text() == "whole\n" and temporaries(out) == []


def test_a_process_that_opens_its_folder_twice_shares_its_lock(tmp_path):
    out = tmp_path / "run"
    first = StageStore.open(out, TINY)
    mine = out / f".x.npz.pid{os.getpid()}.a1b2c3d4.tmp"  # as if a thread of the run were writing it
    mine.write_text("in flight")
    with StageStore.open(out, TINY):  # e.g. a report that reads the stages while the run holds them
        assert mine.exists()  # a second hold sweeps nothing: what is there may be the first's work in flight
    assert (out / LOCK_NAME).exists()  # still the first one's
    first.close()
    assert not (out / LOCK_NAME).exists()


def test_temporaries_name_their_writer(tmp_path):
    seen = []
    atomic_write(tmp_path / "f.bin", lambda f: seen.extend(p.name for p in tmp_path.iterdir()))
    assert len(seen) == 1 and seen[0].startswith(f".f.bin.pid{os.getpid()}.") and seen[0].endswith(".tmp")
