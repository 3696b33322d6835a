"""Where numba keeps ERA's compiled kernels: one folder per digest of the kernel sources.

numba's own cache checks only the file a kernel is defined in, so a kernel that calls a kernel of
another module, or reads another module's constant, keeps the old code after that module is edited
(docs/hardening.md). Keyed on the bytes of every kernel module and of every ``era`` module they import,
an edit to any of them compiles the kernels afresh (about 20 s on 2 cores) and never flies stale code.
:func:`configure` runs on ``import era`` and sets ``NUMBA_CACHE_DIR`` for the process (so numba kernels
of the user's own, compiled after it, are cached there too); a ``NUMBA_CACHE_DIR`` set by the user is
left as it is.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import sys
import time
from pathlib import Path

#: The modules under ``era/`` that define numba kernels (a test holds this to the sources).
KERNEL_MODULES = (
    "controllers/era.py", "forecast/kernels.py", "forecast/motion.py", "forecast/search.py",
    "forecast/tracker_kernels.py", "retrieval/compiled.py", "retrieval/confidence.py", "retrieval/selection.py",
    "retrieval/verify.py",
    "world/events.py",
)
#: Folders of other digests kept beside the current one (other checkouts, earlier edits), the most recent first.
KEEP = 8
#: A folder used within this many seconds is never removed (a process of another checkout may be using it).
IN_USE_S = 86_400.0
_DIGEST = re.compile(r"^[0-9a-f]{16}$")
#: ``from era.x.y import ...`` and ``import era.x.y``, at any indentation.
_IMPORT = re.compile(r"^\s*(?:from|import)\s+(era(?:\.\w+)+)", re.MULTILINE)


def digest_modules(root: str | os.PathLike | None = None) -> tuple[str, ...]:
    """The modules the digest covers, relative to ``root`` (the ``era`` package when None): the kernel modules
    and every ``era`` module they import, whose constants and kernels numba builds into theirs."""
    root = Path(__file__).parent if root is None else Path(root)
    out = set(KERNEL_MODULES)
    for rel in KERNEL_MODULES:
        try:
            text = (root / rel).read_text()
        except OSError:
            continue
        for name in _IMPORT.findall(text):
            parts = name.split(".")[1:]
            for candidate in ("/".join(parts) + ".py", "/".join(parts) + "/__init__.py"):
                if (root / candidate).is_file():
                    out.add(candidate)
                    break
    return tuple(sorted(out))


def sources_digest(root: str | os.PathLike | None = None) -> str:
    """16 hex digits of :func:`digest_modules`' paths and bytes under ``root`` (the ``era`` package when None)."""
    root = Path(__file__).parent if root is None else Path(root)
    h = hashlib.sha256()
    for rel in digest_modules(root):
        h.update(rel.encode() + b"\0")
        try:
            h.update((root / rel).read_bytes())
        except OSError:
            h.update(b"<missing>")
        h.update(b"\0")
    return h.hexdigest()[:16]


def cache_root() -> Path:
    """The folder the digests' folders live in: ``$XDG_CACHE_HOME/era/numba`` (``~/.cache`` by default)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "era" / "numba"


def configure() -> Path | None:
    """Point numba's cache at this digest's folder (and prune old digests' folders); returns it, or None where
    the user chose a cache folder or none can be made (then numba's default, beside the sources)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    root = cache_root()
    path = root / sources_digest()
    try:
        path.mkdir(parents=True, exist_ok=True)
        os.utime(path)
    except OSError:
        return None
    os.environ["NUMBA_CACHE_DIR"] = str(path)  # read when numba is imported, and whenever numba re-reads the environment
    if "numba" in sys.modules:  # imported already: its settings are read
        sys.modules["numba"].core.config.CACHE_DIR = str(path)
    prune(root, keep=path.name)
    return path


def prune(root: Path, keep: str) -> list[Path]:
    """Remove digest folders under ``root`` beyond the :data:`KEEP` most recently used, never ``keep`` nor one
    used within :data:`IN_USE_S`; only folders named as a digest are touched. Returns what was removed."""
    try:
        folders = [p for p in root.iterdir() if p.is_dir() and _DIGEST.match(p.name) and p.name != keep]
        folders.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return []
    now, removed = time.time(), []
    for p in folders[KEEP:]:
        try:
            if now - p.stat().st_mtime > IN_USE_S:
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p)
        except OSError:
            continue
    return removed
