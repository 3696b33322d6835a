"""One process at a time in a folder: ``FOLDER/.lock`` names its owner, and a second opener is refused.

The owner holds an exclusive ``flock`` on the lock file for as long as it runs. The kernel drops it
when the process ends in any way (SIGKILL included), so a lock file left behind is known to be stale
and is taken over, with no race between two processes that find it at once, and no pid that a new
process reused can keep the folder locked. The file holds the owner's record (JSON: pid, host, start
time, command), which is what a refused process is told. Opening a folder this process already holds
shares the lock (counted); the last release deletes the file, and whatever is still held at exit is
released then.
"""

from __future__ import annotations

import atexit
import fcntl
import json
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from era.errors import InputError

LOCK_NAME = ".lock"
FORMAT, VERSION = "era-folder-lock", 1
_READ_TRIES, _READ_WAIT_S = 20, 0.01  # an owner writes its record right after it takes the lock


def process_alive(pid: int) -> bool:
    """Whether ``pid`` is a running process on this host (a zombie, ended but not yet reaped, is not)."""
    if pid <= 0:  # os.kill(0, ...) would signal this process's whole group
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:  # no /proc (or it just ended): kill said it was there
        return True
    return stat.rpartition(")")[2].split()[:1] != ["Z"]


@dataclass(frozen=True)
class LockOwner:
    """Who holds (or held) a folder: the record in its lock file."""

    pid: int
    host: str
    started_at: float
    command: str

    @classmethod
    def me(cls, command: str) -> "LockOwner":
        return cls(os.getpid(), socket.gethostname(), time.time(), command)

    def describe(self) -> str:
        since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.started_at))
        return f"pid {self.pid} on {self.host}, since {since}"

    def encode(self) -> bytes:
        return json.dumps({"format": FORMAT, "version": VERSION, "pid": self.pid, "host": self.host,
                           "started_at": self.started_at, "command": self.command}).encode() + b"\n"

    @classmethod
    def decode(cls, raw: bytes) -> "LockOwner | None":
        """The record in ``raw``; ``None`` for anything else (empty: its owner has not written it yet)."""
        try:
            d = json.loads(raw)
            return cls(int(d["pid"]), str(d["host"]), float(d["started_at"]), str(d["command"]))
        except (ValueError, TypeError, KeyError):
            return None


@dataclass
class _Held:
    fd: int
    owner: LockOwner
    count: int


#: The locks this process holds, by the lock file's real path.
_HELD: dict[str, _Held] = {}


@dataclass(frozen=True)
class FolderLock:
    """This process's hold on ``path`` (a folder's lock file); ``took_over`` is the record of the
    dead owner whose lock file it found, ``None`` if it found none."""

    path: Path
    owner: LockOwner
    took_over: LockOwner | None = None
    shared: bool = False
    """This process held the folder already (it opened it twice): whatever is in it may be its own work in flight."""

    @classmethod
    def acquire(cls, folder: str | os.PathLike, command: str, flag: str = "--out") -> "FolderLock":
        """Hold ``folder`` for this process, or raise InputError (one line naming the owner's pid)
        while another process holds it."""
        path = Path(folder) / LOCK_NAME
        held = _HELD.get(os.path.realpath(path))
        if held is not None and held.owner.pid == os.getpid():  # not a parent's, inherited by fork
            held.count += 1
            return cls(path, held.owner, shared=True)
        fd = _open_locked(path, flag)
        stale = _read(fd)
        me = LockOwner.me(command)
        os.ftruncate(fd, 0)
        os.pwrite(fd, me.encode(), 0)
        _HELD[os.path.realpath(path)] = _Held(fd, me, 1)
        return cls(path, me, stale)

    def release(self) -> None:
        """Give the folder up (the last of this process's holds deletes the lock file)."""
        key = os.path.realpath(self.path)
        held = _HELD.get(key)
        if held is None or held.owner.pid != os.getpid():
            return
        held.count -= 1
        if held.count == 0:
            del _HELD[key]
            _drop(self.path, held.fd)


def _open_locked(path: Path, flag: str) -> int:
    """A descriptor of ``path`` holding its exclusive lock; refuses while another process holds it."""
    for _ in range(_READ_TRIES):
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = _wait_record(fd)
            os.close(fd)
            raise InputError(_refusal(path, owner, flag)) from None
        except OSError as e:
            os.close(fd)
            raise InputError(f"{flag} {path.parent}: cannot lock {path} ({e.strerror}); ERA needs a folder on a "
                             "file system with file locks") from None
        if _same_file(fd, path):
            return fd
        os.close(fd)  # its owner released it (deleted the file) between our open and lock: lock the new one
    raise InputError(f"{flag} {path.parent}: could not lock {path}: other processes keep taking and releasing it")


def _refusal(path: Path, owner: LockOwner | None, flag: str) -> str:
    """The one line that refuses a held folder, naming its owner."""
    if owner is None:
        return f"{flag} {path.parent}: in use by another process (its lock {path} names no owner); use another folder"
    ended = ""
    if owner.host == socket.gethostname() and not process_alive(owner.pid):
        ended = f"; pid {owner.pid} has ended, but processes it started still hold the folder"
    return (f"{flag} {path.parent}: in use by another {owner.command} ({owner.describe()}){ended}; "
            f"wait for it to finish or use another folder")


def _read(fd: int) -> LockOwner | None:
    return LockOwner.decode(os.pread(fd, 4096, 0))


def _wait_record(fd: int) -> LockOwner | None:
    """The owner's record, waiting briefly for an owner that has just taken the lock to write it."""
    for _ in range(_READ_TRIES):
        owner = _read(fd)
        if owner is not None:
            return owner
        time.sleep(_READ_WAIT_S)
    return None


def _same_file(fd: int, path: Path) -> bool:
    try:
        a, b = os.fstat(fd), os.stat(path)
    except FileNotFoundError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _drop(path: Path, fd: int) -> None:
    """Delete the lock file (if it is still the one this descriptor locks), then unlock it."""
    if _same_file(fd, path):
        path.unlink(missing_ok=True)
    os.close(fd)


@atexit.register
def _release_all() -> None:
    """Release at exit what this process still holds (a forked child leaves its parent's alone)."""
    for key, held in list(_HELD.items()):
        if held.owner.pid == os.getpid():
            del _HELD[key]
            _drop(Path(key), held.fd)
