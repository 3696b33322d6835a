"""Versioned, hashed, atomically written array files (no pickle anywhere).

Every file is a NumPy ``.npz`` holding named arrays plus a JSON header entry with the file
kind, its format version and a SHA-256 over the arrays. Loading refuses a file that is
truncated, bit-flipped, of another version or kind, or not ERA's, with one clear message.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from era.errors import DataFormatError

HEADER = "__era_header__"


def _umask() -> int:
    """The process's umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def follow_umask(path: str | os.PathLike, directory: bool = False) -> None:
    """Give a file made by ``mkstemp`` / ``mkdtemp`` (mode 0600 / 0700) the mode a plain
    ``open`` / ``mkdir`` would have given it under the user's umask."""
    os.chmod(path, (0o777 if directory else 0o666) & ~_umask())


#: A temporary's name: ``.NAME.pidPID.RANDOM.tmp`` (or ``.NAME.old-PID``, a folder being replaced); older
#: ERA versions wrote ``.NAME.RANDOM.tmp``, naming no writer.
_WRITER = re.compile(r"\.pid(\d+)\.[^.]+\.tmp$|\.old-(\d+)$")


def temp_prefix(final: Path) -> str:
    """The start of a temporary's name for ``final``: hidden, and naming the writing process, so that
    a sweep of leftovers can tell a live writer's temporary from a dead one's."""
    return f".{final.name}.pid{os.getpid()}."


def temp_writer(name: str) -> int | None:
    """The pid of the process that made the temporary ``name`` (``None``: its name carries none)."""
    m = _WRITER.search(name)
    return int(m.group(1) or m.group(2)) if m else None


def make_temp_dir(final: Path) -> Path:
    """A hidden temporary directory beside ``final`` (renamed into place when complete), with
    the mode the user's umask gives new directories."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(final), suffix=".tmp", dir=final.parent))
    follow_umask(tmp, directory=True)
    return tmp


def atomic_write(path: str | os.PathLike, write: Callable[[Any], None], mode: str = "wb") -> Path:
    """Write a file through ``write(fileobj)`` to a temporary name, fsync, then rename over ``path``
    (the file gets the mode the user's umask gives new files)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path), suffix=".tmp", dir=path.parent)
    try:
        follow_umask(tmp)
        with os.fdopen(fd, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Atomically write a text file."""
    return atomic_write(path, lambda f: f.write(text), mode="w")


def json_digest(data: dict[str, Any]) -> str:
    """SHA-256 of a JSON object's canonical text, its own ``sha256`` field left out."""
    body = {k: v for k, v in data.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, allow_nan=False, separators=(",", ":")).encode()).hexdigest()


def write_json(path: str | os.PathLike, data: Any) -> Path:
    """Atomically write JSON (NaN refused: undefined values must be ``null``).

    An artefact (an object with a ``format`` field) also carries the SHA-256 of its own
    content, which :func:`read_json` verifies.
    """
    if isinstance(data, dict) and "format" in data:
        data = {**data, "sha256": json_digest(data)}
    return write_text(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def read_json(path: str | os.PathLike, fmt: str, version: int | tuple[int, ...], what: str) -> dict[str, Any]:
    """A JSON artefact written by :func:`write_json`, refusing another format or version, and
    any file whose content no longer matches its hash (truncated, edited, bit-flipped)."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"{path}: no such file")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataFormatError(f"{path}: unreadable {what} ({type(exc).__name__}: {exc})") from None
    check_identity(path, what, data, "format", fmt, version, lambda: data.get("sha256") == json_digest(data))
    return data


def check_identity(path: Path, what: str, header: Any, key: str, fmt: str, version: int | tuple[int, ...],
                   hash_ok: Callable[[], bool]) -> None:
    """Refuse a file that is not ``fmt`` (under ``header[key]``), of another version (``version``
    may list several a reader accepts), or whose content no longer matches its hash: the checks
    every ERA file goes through."""
    if not isinstance(header, dict) or header.get(key) != fmt:
        found = header.get(key) if isinstance(header, dict) else None
        raise DataFormatError(f"{path}: not an ERA {what} ({key} {found!r}, expected {fmt!r})")
    versions = version if isinstance(version, tuple) else (version,)
    if header.get("version") not in versions:
        raise DataFormatError(f"{path}: {what} format version {header.get('version')!r}, this ERA reads version "
                              f"{' or '.join(map(str, versions))}")
    if not hash_ok():
        raise DataFormatError(f"{path}: {what} does not match its content hash (corrupted or edited)")


def content_hash(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over every array's name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_arrays(path: str | os.PathLike, kind: str, version: int, arrays: dict[str, np.ndarray],
                meta: dict[str, Any] | None = None, compress: bool = False) -> Path:
    """Atomically write ``arrays`` with a header naming ``kind`` and ``version`` (``compress``:
    deflate the entries, as ``np.savez_compressed``; :func:`load_arrays` reads either)."""
    if HEADER in arrays:
        raise ValueError(f"array name {HEADER!r} is reserved")
    header = {"kind": kind, "version": version, "sha256": content_hash(arrays), "meta": meta or {}}
    blob = np.frombuffer(json.dumps(header, allow_nan=False).encode(), dtype=np.uint8)

    def write(f):
        buf = io.BytesIO()
        (np.savez_compressed if compress else np.savez)(buf, **{HEADER: blob}, **arrays)
        f.write(buf.getvalue())

    return atomic_write(path, write)


def load_arrays(path: str | os.PathLike, kind: str,
                version: int | tuple[int, ...]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read a file written by :func:`save_arrays`, verifying kind, version (or one of a tuple of
    versions) and content hash.

    Returns:
        (arrays, meta).
    """
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            if HEADER not in z.files:
                raise DataFormatError(f"{path}: not an ERA file (no header)")
            header = json.loads(z[HEADER].tobytes().decode())
            arrays = {name: z[name] for name in z.files if name != HEADER}
    except DataFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - a damaged zip fails in many ways (zlib, tokenize, NotImplemented...)
        raise DataFormatError(f"{path}: not a readable ERA file ({type(exc).__name__}: {exc})") from None
    check_identity(path, f"{kind!r} file", header, "kind", kind, version,
                   lambda: header.get("sha256") == content_hash(arrays))
    return arrays, header.get("meta", {})


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_manifest(path: str | os.PathLike, fmt: str, version: int, what: str) -> dict[str, Any]:
    """``path/manifest.json`` of a directory artefact (see :func:`read_json`)."""
    path = Path(path)
    if not (path / "manifest.json").is_file():
        raise DataFormatError(f"{path}: not an ERA {what} (no manifest.json)")
    return read_json(path / "manifest.json", fmt, version, what)

