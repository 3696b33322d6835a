"""Output paths that never destroy anything: for every command that writes, a foreign folder, a
file where a folder belongs (or the other way round), and the command's own earlier output are
each handled before any work, in one line on stderr, and nothing of the user's is touched."""

import os
import stat
import subprocess
import sys

import pytest

from era.artifacts.io import atomic_write, make_temp_dir, write_json
from era.artifacts.outputs import OUTPUTS, check_output, is_own_output
from era.cli.main import main
from era.errors import DataFormatError, InputError

#: Every command that writes, with the smallest arguments besides --out (inputs need not exist:
#: --out is checked before anything is read).
WRITERS = {
    "dataset": ["--episodes", "1", "--workers", "1", "--quiet"],
    "pretrain": ["--data", "missing.npz"],
    "bench": ["--methods", "vpf", "--blocks", "medium", "--episodes", "1", "--max-steps", "30", "--workers", "1",
              "--quiet"],
    "explain": ["--checkpoint", "missing"],
    "replay": ["missing.npz"],
    "train-bc": ["--data", "missing.npz"],
    "train-ppo": ["--timesteps", "10"],
    "refine": ["--checkpoint", "missing"],
    "validate": ["--checkpoint", "missing"],
    "latency": ["--checkpoint", "missing"],
    "scale": ["--checkpoint", "missing"],
    "soak": ["--checkpoint", "missing"],
    "robustness": ["--checkpoint", "missing"],
    "ablate": ["--checkpoint", "missing"],
    "fidelity": ["--checkpoint", "missing"],
    "demo": [],
    "reproduce": ["--profile", "tiny"],
}


def test_every_writing_command_is_covered():
    assert set(WRITERS) == set(OUTPUTS)


def fake_own_output(path, command):
    """What an earlier run of ``command`` leaves at ``path`` (its marker files)."""
    kind = OUTPUTS[command]
    for rel, fmt in kind.markers:
        if not rel:  # a single-file output: an ERA .npz of that kind
            from era.artifacts.io import save_arrays

            save_arrays(path, fmt, 1, {"x": [0]})
        else:
            write_json(path / rel, {"format": fmt, "version": 1})


def run(capsys, command, out, *extra):
    rc = main([command, *WRITERS[command], "--out", str(out), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err


@pytest.mark.parametrize("command", sorted(WRITERS))
def test_a_foreign_folder_is_refused_and_left_alone(command, tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    if not OUTPUTS[command].folder:
        out = out / "notes.txt"  # a single-file command pointed at a file that is not its own
    rc, err = run(capsys, command, out)
    assert rc == 2 and len(err) == 1 and "--out" in err[0] and "not" in err[0], err
    assert (tmp_path / "mine" / "notes.txt").read_text() == "my notes"
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == ["notes.txt"]


@pytest.mark.parametrize("command", sorted(WRITERS))
def test_the_wrong_kind_of_path_is_refused(command, tmp_path, capsys):
    if OUTPUTS[command].folder:
        out = tmp_path / "a-file"
        out.write_text("mine")
        expect = "is a file"
    else:
        out = tmp_path / "a-folder"
        out.mkdir()
        expect = "is a folder"
    rc, err = run(capsys, command, out)
    assert rc == 2 and len(err) == 1 and expect in err[0], err
    assert out.exists() and (out.is_dir() or out.read_text() == "mine")


@pytest.mark.parametrize("command", sorted(WRITERS))
def test_own_earlier_output_needs_force_unless_the_command_resumes(command, tmp_path, capsys):
    kind = OUTPUTS[command]
    out = tmp_path / ("data.npz" if not kind.folder else "out")
    if kind.folder:
        out.mkdir()
        for rel, _ in kind.markers:
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
    fake_own_output(out, command)
    assert is_own_output(out, kind)
    if kind.resumes:
        assert check_output(out, command) == out  # resumed as it is
        return
    rc, err = run(capsys, command, out)
    assert rc == 2 and len(err) == 1 and "--force" in err[0], err
    assert check_output(out, command, force=True) == out


def test_an_unfinished_run_of_a_command_that_keeps_a_resume_state_is_accepted(tmp_path):
    from era.artifacts.io import save_arrays
    from era.artifacts.outputs import is_own_unfinished

    kind = OUTPUTS["train-ppo"]
    out = tmp_path / "ppo"
    (rel, fmt), = kind.unfinished
    save_arrays(out / rel, fmt, 1, {"x": [0]})
    assert not is_own_output(out, kind) and is_own_unfinished(out, kind)
    assert check_output(out, "train-ppo") == out == check_output(out, "train-ppo", force=True)
    (out / rel).write_bytes(b"PK\x03\x04 damaged")
    with pytest.raises(DataFormatError, match="unreadable"):
        check_output(out, "train-ppo", force=True)


def test_force_replaces_own_output(tmp_path, capsys):
    out = tmp_path / "d.npz"
    assert run(capsys, "dataset", out)[0] == 0
    assert run(capsys, "dataset", out)[0] == 2
    assert run(capsys, "dataset", out, "--force")[0] == 0
    bench = tmp_path / "bench"
    assert run(capsys, "bench", bench)[0] == 0
    (bench / "notes.txt").write_text("kept")  # a writer of single files deletes nothing of the user's
    assert run(capsys, "bench", bench, "--force")[0] == 0
    assert (bench / "notes.txt").read_text() == "kept"


def test_a_checkpoint_folder_with_user_files_is_never_replaced(tmp_path, tiny_checkpoint):
    from era.retrieval import checkpoint

    ckpt = tiny_checkpoint[1]
    out = tmp_path / "ck"
    checkpoint.save(ckpt, out)
    checkpoint.save(ckpt, out)  # its own earlier checkpoint: replaced
    (out / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="notes.txt"):
        check_output(out, "pretrain", force=True)
    with pytest.raises(InputError, match="notes.txt"):
        checkpoint.save(ckpt, out)
    assert (out / "notes.txt").read_text() == "mine"
    afile = tmp_path / "a-file"
    afile.write_text("x")
    with pytest.raises(InputError, match="is a file"):
        checkpoint.save(ckpt, afile)
    assert afile.read_text() == "x" and not list(tmp_path.glob(".a-file*"))


def test_refusal_is_one_line_without_traceback(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    r = subprocess.run([sys.executable, "-m", "era.cli", "pretrain", "--data", "d.npz", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert "not an ERA checkpoint" in r.stderr


def test_output_formats_are_the_modules_own():
    from era.controllers import mlp
    from era.eval import report, robustness
    from era.eval.perf import latency, scale, soak
    from era.reproduce import stages
    from era.retrieval import checkpoint
    from era.train import dataset
    from era.train.refine import run as refine

    fmt = {c: dict(OUTPUTS[c].markers) for c in OUTPUTS}
    assert fmt["dataset"][""] == dataset.KIND and fmt["pretrain"]["manifest.json"] == checkpoint.FORMAT
    assert fmt["bench"]["results.json"] == report.RESULTS_FORMAT == fmt["demo"]["results.json"]
    assert fmt["train-bc"]["manifest.json"] == mlp.FORMAT == fmt["train-ppo"]["manifest.json"]
    assert fmt["refine"]["run.json"] == refine.RUN_FORMAT and fmt["soak"]["soak.json"] == soak.FORMAT
    assert fmt["latency"]["latency.json"] == latency.FORMAT and fmt["scale"]["scale.json"] == scale.FORMAT
    assert fmt["reproduce"]["manifest.json"] == stages.FORMAT
    from era.train import ppo_state

    assert dict(OUTPUTS["train-ppo"].unfinished) == {f"{ppo_state.RESUME_DIR}/{ppo_state.STATE_FILE}": ppo_state.KIND}
    assert fmt["robustness"]["robustness.json"] == robustness.FORMAT


def test_files_and_folders_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        f = atomic_write(tmp_path / "f.txt", lambda fh: fh.write(b"x"))
        d = make_temp_dir(tmp_path / "d")
        assert stat.S_IMODE(f.stat().st_mode) == 0o644 and stat.S_IMODE(d.stat().st_mode) == 0o755
        os.umask(0o077)
        g = atomic_write(tmp_path / "g.txt", lambda fh: fh.write(b"x"))
        assert stat.S_IMODE(g.stat().st_mode) == 0o600
    finally:
        os.umask(old)


def test_errors_name_the_flag_not_the_config_field(capsys):
    assert main(["bench", "--blocks", "nightmare", "--out", "x"]) == 2
    err = capsys.readouterr().err
    assert "--blocks 'nightmare'" in err and "config field" not in err


def test_every_flag_has_help_and_help_shows_defaults_and_choices():
    from era.cli.main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        for action in p._actions:
            if action.option_strings and action.dest != "help":
                assert action.help, f"era {name} {action.option_strings[0]} has no help line"
    text = sub.choices["reproduce"].format_help()
    assert "tiny" in text and "quick" in text and "full" in text
    bench = sub.choices["bench"].format_help()
    assert "oracle" in bench or "vpf, era" in bench
    assert "(default: 10)" in bench and "medium,extreme" in bench
    for name in ("validate", "explain"):
        assert "--blocks" in sub.choices[name].format_help()
