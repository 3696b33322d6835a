"""The stage cache of ``era reproduce``: each finished stage leaves a marker, so a re-run skips it.

``OUT/manifest.json`` records the run's config and its fingerprint (SHA-256 of the config);
a folder that holds another config's run is refused, never mixed. ``OUT/stages/NAME.json`` is
written (atomically) only after the stage's artefacts are complete, so an interrupted stage
simply runs again. A failing stage stops the run with its name; finished stages stay.

One process at a time runs in a folder: :meth:`StageStore.open` takes ``OUT/.lock`` (see
:mod:`era.artifacts.lock`) and refuses a folder another live process holds; the lock is released
when the store is closed. It then sweeps the temporaries that killed writers left behind, and
only those: a temporary whose writer (named in it) still runs is a write in flight.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from era.artifacts.io import read_json, read_manifest, temp_writer, write_json
from era.artifacts.lock import FolderLock, process_alive
from era.config import to_dict
from era.errors import EraError, InputError
from era.reproduce.config import ReproduceConfig

FORMAT, STAGE_FORMAT = "era-reproduce", "era-reproduce-stage"
VERSION = 1


class StageError(EraError, RuntimeError):
    """A stage failed; the message names it and the run's finished stages are kept."""


def fingerprint(cfg: ReproduceConfig) -> str:
    return hashlib.sha256(json.dumps(to_dict(cfg), sort_keys=True).encode()).hexdigest()


def _abandoned(name: str) -> bool:
    """Whether a temporary is a leftover: its writer ended, or is this process (which has no write in
    flight while it opens the folder), or is not named (an older ERA's, written before the lock)."""
    pid = temp_writer(name)
    return pid is None or pid == os.getpid() or not process_alive(pid)


def _sweep_temporaries(out: Path) -> None:
    """Remove what killed writes left behind (temporaries are never read, only renamed into place),
    leaving a live process's writes in flight alone."""
    leftovers = [p for p in (*out.rglob(".*.tmp"), *out.rglob(".*.old-*")) if _abandoned(p.name)]
    for p in sorted(leftovers, key=lambda p: len(p.parts), reverse=True):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)


def _start_run(out: Path, cfg: ReproduceConfig, fp: str) -> None:
    """Make ``out`` a new run of ``cfg``: a missing or empty folder gets its manifest."""
    if out.exists() and any(out.iterdir()):
        raise InputError(f"--out {out}: not empty and not an era reproduce run; use a new folder")
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "manifest.json", {"format": FORMAT, "version": VERSION, "profile": cfg.profile,
                                       "fingerprint": fp, "config": to_dict(cfg)})


def _check_run(out: Path, fp: str) -> None:
    """Refuse a folder that holds another config's run: runs are never mixed."""
    data = read_manifest(out, FORMAT, VERSION, "reproduce run")
    if data.get("fingerprint") != fp:
        raise InputError(f"--out {out}: holds a run of another config (profile {data.get('profile')!r}, "
                         f"fingerprint {str(data.get('fingerprint'))[:12]}, this one {fp[:12]}); "
                         "use a new folder")


@dataclass
class StageStore:
    """The stage markers of one output folder; use it as a context manager (or :meth:`close` it) to
    release the folder's lock."""

    out: Path
    config: ReproduceConfig
    ran: list[str] = field(default_factory=list)
    """Stages executed (not skipped) by this process, in order."""
    skipped: list[str] = field(default_factory=list)
    lock: FolderLock | None = field(default=None, repr=False, compare=False)
    """This process's hold on the folder (``None``: opened to read, see :meth:`view`)."""

    @classmethod
    def open(cls, out: str | os.PathLike, cfg: ReproduceConfig) -> "StageStore":
        """Open ``out`` for ``cfg`` (a new folder, or one holding a run of exactly this config) and
        hold it: a folder another live process holds is refused, naming its pid."""
        out, fp = Path(out), fingerprint(cfg)
        if not (out / "manifest.json").exists():
            _start_run(out, cfg, fp)
        lock = FolderLock.acquire(out, "era reproduce")
        if lock.took_over is not None:
            print(f"[reproduce] {out}: took over the lock left by {lock.took_over.describe()}, "
                  "which ended without releasing it", flush=True)
        try:
            _check_run(out, fp)  # again under the lock: a process that started beside this one may have won
            (out / "stages").mkdir(exist_ok=True)
            if not lock.shared:  # a second hold of this process's: its temporaries may be writes in flight
                _sweep_temporaries(out)
        except BaseException:
            lock.release()
            raise
        return cls(out, cfg, lock=lock)

    @classmethod
    def view(cls, out: str | os.PathLike, cfg: ReproduceConfig) -> "StageStore":
        """Read the finished stages of ``out``'s run of ``cfg`` without holding the folder, so that
        it works beside the process running it (nothing is swept, no stage may be run)."""
        out = Path(out)
        _check_run(out, fingerprint(cfg))
        return cls(out, cfg)

    def close(self) -> None:
        """Release the folder (a store opened to read holds nothing)."""
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    def __enter__(self) -> "StageStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _marker(self, name: str) -> Path:
        return self.out / "stages" / f"{name}.json"

    def done(self, name: str) -> bool:
        path = self._marker(name)
        if not path.exists():
            return False
        return self.info(name).get("fingerprint") == fingerprint(self.config)

    def info(self, name: str) -> dict[str, Any]:
        """What a finished stage recorded (its result summary and wall time); a marker that does
        not match its hash is refused (delete it to run the stage again)."""
        return read_json(self._marker(name), STAGE_FORMAT, VERSION, f"stage marker of {name!r}")

    def timings(self) -> dict[str, tuple[float, float]]:
        """Every finished stage's (start, end) in Unix seconds, in the order they finished. The end
        is the marker's ``finished_at`` (its file time for markers written before that field)."""
        spans = {}
        for path in (self.out / "stages").glob("*.json"):
            info = self.info(path.stem)
            end = float(info.get("finished_at", path.stat().st_mtime))
            spans[info["stage"]] = (end - float(info["wall_s"]), end)
        return dict(sorted(spans.items(), key=lambda kv: kv[1][1]))

    def run(self, name: str, fn: Callable[[], dict[str, Any] | None], wall_s: float | None = None) -> dict[str, Any]:
        """Run stage ``name`` unless it is done; returns its recorded info. ``wall_s`` records the
        time of work done elsewhere (a parallel task) instead of the time ``fn`` takes."""
        if self.done(name):
            self.skipped.append(name)
            return self.info(name)
        if self.lock is None:
            raise RuntimeError(f"stage {name!r}: {self.out} was opened to read (StageStore.view), not to run stages")
        print(f"[reproduce] stage {name} ...", flush=True)
        tic = time.perf_counter()
        try:
            result = fn() or {}
        except Exception as e:  # noqa: BLE001 - re-raised with the stage named
            raise StageError(f"stage {name!r} failed: {type(e).__name__}: {e} "
                             f"(finished stages are kept in {self.out}/stages)") from e
        info = {"format": STAGE_FORMAT, "version": VERSION, "stage": name, "fingerprint": fingerprint(self.config),
                "wall_s": time.perf_counter() - tic if wall_s is None else wall_s,
                "finished_at": time.time(), "result": result}
        write_json(self._marker(name), info)
        self.ran.append(name)
        print(f"[reproduce] stage {name} done in {info['wall_s']:.1f} s", flush=True)
        return info
