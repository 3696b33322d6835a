"""The ``era`` command as a user runs it."""

import json
import subprocess
import sys

import pytest

from era.cli import main


def era(*args):
    return subprocess.run([sys.executable, "-m", "era.cli", *args], capture_output=True, text=True, timeout=300)


def test_every_command_has_help():
    for cmd in ("dataset", "bench", "bench-world", "demo"):
        r = era(cmd, "--help")
        assert r.returncode == 0 and "usage: era" in r.stdout


def test_dataset_and_bench_commands(tmp_path):
    ds = tmp_path / "expert.npz"
    assert main(["dataset", "--episodes", "2", "--seed", "1", "--out", str(ds), "--quiet", "--workers", "1"]) == 0
    assert ds.is_file()
    out = tmp_path / "bench"
    assert main(["bench", "--methods", "vpf", "--blocks", "medium", "--episodes", "1", "--max-steps", "100",
                 "--out", str(out), "--quiet", "--workers", "1"]) == 0
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert rows[0]["method"] == "vpf" and rows[0]["difficulty"] == "medium"
    assert (out / "results.csv").is_file() and (out / "results.png").is_file()


@pytest.mark.parametrize("args, message", [
    (["bench", "--methods", "vpf,warp", "--out", "x"], "unknown method 'warp'"),
    (["bench", "--blocks", "nightmare", "--out", "x"], "blocks"),
    (["bench", "--episodes", "0", "--out", "x"], "expected an integer > 0"),
    (["dataset", "--episodes", "-3", "--out", "x"], "expected an integer"),
    (["bench", "--scenario", "/nonexistent.json", "--out", "x"], "no such scenario file"),
])
def test_bad_usage_is_one_line_on_stderr(args, message, tmp_path):
    r = era(*args)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr


def test_truncated_dataset_is_refused_by_loading(tmp_path):
    from era import dataset
    from era.errors import DataFormatError

    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 broken")
    with pytest.raises(DataFormatError):
        dataset.load(bad)
