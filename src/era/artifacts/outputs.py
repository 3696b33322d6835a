"""Output paths that never destroy anything: every command checks ``--out`` before doing any work.

A path that exists is one of: nothing yet (missing, or an empty folder) — written; the
command's own earlier output (its marker file says so) — resumed by commands that resume,
replaced by the others only with ``--force``; the command's own unfinished run (its resume
state, for commands that keep one) — resumed, or started afresh with ``--force``; anything
else — refused. A file where a folder is expected (or the other way round) is refused too.
Refusals are :class:`InputError`s, which the CLI prints as one line naming the flag.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from era.errors import DataFormatError, InputError

_HEADER = "__era_header__"  # the header entry of era.artifacts.io's .npz files


@dataclass(frozen=True)
class OutputKind:
    """What a command writes at ``--out`` and how to recognise an earlier one."""

    what: str
    """Name in messages, e.g. ``ERA checkpoint``."""
    markers: tuple[tuple[str, str], ...]
    """``(relative path, format)`` pairs that all mark the command's own output (``""``: the
    output file itself); the format is a JSON artefact's ``format`` or an .npz file's kind."""
    folder: bool = True
    """A folder (else a single file)."""
    resumes: bool = False
    """Re-running the same command on its own output resumes it (no ``--force`` needed)."""
    unfinished: tuple[tuple[str, str], ...] = ()
    """Markers (as ``markers``) of the command's own unfinished run: re-running resumes it without
    ``--force`` (with it, the command starts afresh). Empty: the command keeps no resume state."""
    replaced_whole: tuple[str, ...] | None = None
    """For folders the writer replaces as a whole: the names, besides the files the marker's
    manifest lists, that may be in it. Anything else in it is the user's, and is refused even
    with ``--force``. ``None``: the writer only writes its own files and deletes nothing."""


#: Every command that writes, by name. (Formats are the modules' constants; a test keeps them equal.)
OUTPUTS: dict[str, OutputKind] = {
    "dataset": OutputKind("ERA expert data set", (("", "expert-dataset"),), folder=False),
    "pretrain": OutputKind("ERA checkpoint", (("manifest.json", "era-checkpoint"),),
                           replaced_whole=("manifest.json", "pretrain_losses.csv", "pretrain_losses.png",
                                           "pretrain_report.json")),
    "bench": OutputKind("ERA benchmark output", (("results.json", "era-bench-results"),)),
    "explain": OutputKind("ERA explanation", (("explain.json", "era-explain"),)),
    "replay": OutputKind("ERA replay page", (("replay.json", "era-replay"),)),
    "train-bc": OutputKind("ERA BC model", (("manifest.json", "era-mlp-policy"),)),
    "train-ppo": OutputKind("ERA PPO model", (("manifest.json", "era-mlp-policy"),),
                            unfinished=(("resume/state.npz", "era-ppo-resume"),)),
    "refine": OutputKind("ERA refinement run", (("run.json", "era-refine-run"),), resumes=True),
    "validate": OutputKind("ERA validation", (("validate.json", "era-validate"),)),
    "latency": OutputKind("ERA latency report", (("latency.json", "era-latency"),)),
    "scale": OutputKind("ERA scalability report", (("scale.json", "era-scale"),)),
    "soak": OutputKind("ERA soak report", (("soak.json", "era-soak"),)),
    "fidelity": OutputKind("ERA fidelity report", (("fidelity.json", "era-fidelity"),)),
    "robustness": OutputKind("ERA robustness report", (("robustness.json", "era-robustness"),)),
    "demo": OutputKind("ERA demo output", (("results.json", "era-bench-results"), ("era0/manifest.json", "era-checkpoint"))),
    "reproduce": OutputKind("ERA reproduction", (("manifest.json", "era-reproduce"),), resumes=True),
    "ablate": OutputKind("ERA ablation", (("ablation.json", "era-ablation"),), resumes=True),
}


def file_format(path: Path) -> str | None:
    """The format a file says it has (a JSON artefact's ``format``, an ERA .npz file's kind), or
    ``None`` for anything else. Light on purpose: no hash or version check (loading does those)."""
    if not path.is_file():
        return None
    try:
        with path.open("rb") as f:
            head = f.read(2)
        if head == b"PK":
            with np.load(path, allow_pickle=False) as z:
                if _HEADER not in z.files:
                    return None
                return json.loads(z[_HEADER].tobytes().decode()).get("kind")
        data = json.loads(path.read_text())
        return data.get("format") if isinstance(data, dict) else None
    except Exception:  # noqa: BLE001 - unreadable in any way: not recognisably ours
        return None


def is_own_output(path: Path, kind: OutputKind) -> bool:
    """Whether ``path`` holds this kind of output (every marker present with its format). A marker
    file that is there but unreadable (truncated, bit-flipped) is refused as corrupt: it is
    neither safely ours nor safely someone else's."""
    return _marked(path, kind.markers, kind)


def is_own_unfinished(path: Path, kind: OutputKind) -> bool:
    """Whether ``path`` holds this command's own unfinished run (its resume state's markers)."""
    return bool(kind.unfinished) and _marked(path, kind.unfinished, kind)


def _marked(path: Path, markers: tuple[tuple[str, str], ...], kind: OutputKind) -> bool:
    """Whether every marker is present with its format (an unreadable one is refused as corrupt)."""
    for rel, fmt in markers:
        marker = path / rel if rel else path
        found = file_format(marker)
        if found is None and marker.is_file() and (rel or marker.suffix == ".npz"):
            raise DataFormatError(f"{marker}: unreadable (corrupted?); it marks an {kind.what}, so ERA will not "
                                  "write there: move it away or choose another path")
        if found != fmt:
            return False
    return True


def _foreign(path: Path, kind: OutputKind) -> list[str]:
    """Entries of a folder that the writer would delete but did not write (``replaced_whole``)."""
    if kind.replaced_whole is None:
        return []
    known = set(kind.replaced_whole)
    try:
        known |= set(json.loads((path / kind.markers[0][0]).read_text()).get("files", {}))
    except (OSError, ValueError, AttributeError):
        pass
    return sorted(p.name for p in path.iterdir() if p.name not in known)


def check_output(path: str | Path, command: str, force: bool = False, flag: str = "--out") -> Path:
    """Refuse ``path`` as ``command``'s output unless writing there destroys nothing.

    Returns the path. Raises InputError (one line, naming ``flag``) for a foreign path, a file
    where a folder is expected or the other way round, or the command's own earlier output
    without ``force`` (commands that resume accept their own output as it is).
    """
    kind = OUTPUTS[command]
    p = Path(path)
    if not p.exists() and not p.is_symlink():
        if p.parent.exists() and not p.parent.is_dir():
            raise InputError(f"{flag} {p}: its parent {p.parent} is a file, not a folder")
        return p
    if kind.folder and not p.is_dir():
        raise InputError(f"{flag} {p} is a file, and this command writes a folder ({kind.what}); choose another path")
    if not kind.folder and p.is_dir():
        raise InputError(f"{flag} {p} is a folder, and this command writes a file ({kind.what}); choose another path")
    if kind.folder and not any(p.iterdir()):
        return p  # an empty folder holds nothing to lose
    if not is_own_output(p, kind):
        if is_own_unfinished(p, kind):
            return p  # resumed, or started afresh with --force
        holds = "holds files that are not" if kind.folder else "is not"
        raise InputError(f"{flag} {p} exists and {holds} an {kind.what}; choose another path "
                         "(ERA never writes over what it did not write)")
    foreign = _foreign(p, kind)
    if foreign:
        listed = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise InputError(f"{flag} {p} holds an {kind.what} and other files ({listed}) that replacing it would delete; "
                         "choose another path")
    if kind.resumes or force:
        return p
    raise InputError(f"{flag} {p} holds an earlier {kind.what}; pass --force to replace it, or choose another path")
