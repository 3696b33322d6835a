"""``era replay``: one self-contained page that replays recorded flights in 3-D.

:func:`write_page` turns one or more :class:`era.eval.recording.Recording` (say ERA and VPF on the
same seed) into ``replay.html``: three.js (vendored, MIT, ``vendor/``), the page's own script
(``app.js``) and the flights' columns are inlined, so the file opens offline, from disk, in
any browser with WebGL. Arrays travel as one gzip-compressed blob of their little-endian bytes
(float32 for positions; base64 in the page, inflated there by the browser's
``DecompressionStream``), not as JSON numbers; intruder slots that were never active are left
out. three.js travels compressed the same way, under a comment giving its MIT licence.

The page: the 3-D scene (ego paths, goal, the ground plane z = 0, intruders as spheres of
their true radius), a time slider with play/pause and the warning / collision / forced-nearest steps
marked on a timeline, orbit (drag), pan (right drag or shift-drag) and zoom (wheel); runs
overlaid or side by side; a side panel with the current step's command decomposition and
retrieved entries, whose stored scene (clicked) is drawn around the ego beside the current
scene. For a controller with a world model (the belief columns), the step's believed bodies are drawn
around the ego with their forecast paths and uncertainty, beside the true path each body then flew
(a toggle hides them), and the panel lists them. ``window.eraReplay`` exposes its state (the step, rendered positions) for tests.
"""

from __future__ import annotations

import base64
import gzip
import json
import os
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from era import __version__
from era.artifacts.io import file_sha256, write_json, write_text
from era.errors import InputError
from era.eval.recording import BELIEF_COLUMNS
from era.world.config import WorldConfig

FORMAT, VERSION = "era-replay", 1
PAGE = "replay.html"
_DTYPES = {"float32": "f4", "int8": "i1", "uint8": "u1", "int16": "i2", "int32": "i4"}


def _asset(name: str) -> str:
    return resources.files(__package__).joinpath(name).read_text(encoding="utf-8")


class _Blob:
    """Arrays packed one after another (each 8-byte aligned) into one byte string."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.size = 0

    def add(self, a: np.ndarray) -> dict[str, Any]:
        """``{"dtype", "shape", "offset"}`` of ``a`` in the blob (bools as uint8, int64 as int32,
        floats as float32, little-endian)."""
        a = _plain(a)
        data = a.tobytes()
        ref = {"dtype": _DTYPES[a.dtype.name], "shape": list(a.shape), "offset": self.size}
        pad = (-len(data)) % 8
        self.parts.append(data + b"\0" * pad)
        self.size += len(data) + pad
        return ref

    def encoded(self) -> str:
        return _gzip64(b"".join(self.parts))


def _gzip64(data: bytes) -> str:
    """gzip (no time stamp: the same input gives the same page) and base64."""
    return base64.b64encode(gzip.compress(data, compresslevel=9, mtime=0)).decode("ascii")


def _plain(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype == bool:
        a = a.astype(np.uint8)
    elif a.dtype.kind in "iu" and a.dtype.itemsize > 4:
        a = a.astype(np.int32)
    elif a.dtype.kind == "f":
        a = a.astype(np.float32)
    if a.dtype.name not in _DTYPES:
        raise InputError(f"array: dtype {a.dtype} cannot be embedded")
    return np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))


_RUN_COLUMNS = (
    "ego_pos", "ego_vel", "command", "nominal", "residual", "outcome", "min_surface", "event_offsets", "events",
    "retrieved", "forced_nearest", "chosen_cluster", "latent_energy", "confidence", "failsafe", "cand_index", "cand_source",
    "cand_episode", "cand_step", "cand_distance", "cand_reliability", "cand_weight", "cand_used_weight",
    "cand_delta_v", "cand_accepted", "cand_used", "cand_cluster", "cand_action", "cand_scene", "scene_source",
    "scene_episode", "scene_step", "scene_found", "scene_offsets", "scene_events", "scene_context",
)


#: The forecast's check, in recordings of a verified ERA only.
_VERIFY_RUN_COLUMNS = ("verify_flown", "verify_unsafe", "cand_verified", "cand_flown", "cand_clearance",
                       "cand_contact_s", "cand_contact_range", "cand_contact_code")


def belief_truth(rec: Any, slots: np.ndarray) -> dict[str, np.ndarray]:
    """What the page draws as each believed body's true path: ``belief_slot`` [B], its matched slot as the
    page numbers them (the kept ``slots``; -1: none), and ``belief_truth`` [B], how many states after the
    step that slot's true positions continue the path (:meth:`era.eval.recording.Recording.true_path_steps`)."""
    world = rec.believed_slots()
    return {"belief_slot": np.where(world >= 0, np.searchsorted(slots, world), -1).astype(np.int16),
            "belief_truth": rec.true_path_steps(world)}


def run_data(rec: Any, blob: _Blob) -> dict[str, Any]:
    """One recording as the page reads it (its arrays packed into ``blob``)."""
    a = rec.arrays
    slots = np.flatnonzero(a["active"].any(axis=0))
    cols = {name: blob.add(a[name]) for name in (*_RUN_COLUMNS, *_VERIFY_RUN_COLUMNS, *BELIEF_COLUMNS) if name in a}
    cols.update(intr_pos=blob.add(a["intr_pos"][:, slots]), intr_type=blob.add(a["intr_type"][:, slots]),
                intr_radius=blob.add(a["intr_radius"][:, slots]), active=blob.add(a["active"][:, slots]))
    if rec.has_beliefs:
        cols.update({name: blob.add(v) for name, v in belief_truth(rec, slots).items()})
    meta = {k: v for k, v in rec.meta.items() if isinstance(v, (str, int, float, bool, list, type(None)))}
    return {"name": rec.name, "meta": meta, "steps": rec.steps, "k": rec.k, "slots": slots.tolist(), "columns": cols}


def page_data(recordings: list[Any], title: str | None = None) -> dict[str, Any]:
    """Everything the page embeds, as JSON-ready data."""
    if not recordings:
        raise InputError("recordings: expected at least one recording")
    names = [r.name for r in recordings]
    blob = _Blob()
    runs = [run_data(r, blob) for r in recordings]
    for run, n in zip(runs, names):  # unique names for the page's selectors
        dup = sum(1 for m in names[: names.index(n)] if m == n)
        run["name"] = n if names.count(n) == 1 else f"{n} #{dup + 1}"
    seeds = sorted({r.meta.get("seed") for r in recordings}, key=str)
    radius = recordings[0].meta.get("intruder_radius") or list(WorldConfig().intruder_radius)
    return {"format": FORMAT, "version": VERSION, "era_version": __version__,
            "title": title or " vs ".join(names) + f" (seed {', '.join(map(str, seeds))})",
            "type_names": ["drone", "bird", "static", "ground", "ceiling"],
            "type_radius": [float(r) for r in radius], "runs": runs, "blob": blob.encoded()}


def render_page(recordings: list[Any], title: str | None = None) -> str:
    """The page's HTML text."""
    data = json.dumps(page_data(recordings, title), allow_nan=False, separators=(",", ":")).replace("</", "<\\/")
    three = _asset("vendor/three.module.min.js")
    licence = three[: three.index("*/") + 2] if three.startswith("/**") else ""
    if "@license" not in licence:
        raise InputError("vendor/three.module.min.js: its licence header is missing")
    html = _asset("template.html")
    for key, value in (("/*ERA_TITLE*/", _escape(json.loads(data)["title"])), ("/*ERA_DATA*/", data),
                       ("/*ERA_THREE_LICENSE*/", licence.replace("--", "- -")),
                       ("/*ERA_THREE*/", _gzip64(three.encode("utf-8"))), ("/*ERA_APP*/", _asset("app.js"))):
        if key not in html:
            raise InputError(f"template.html: placeholder {key} missing")
        html = html.replace(key, value, 1)
    return html


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def write_page(recordings: list[Any], path: str | os.PathLike, title: str | None = None) -> Path:
    """Write ``replay.html`` (atomically); returns its path."""
    return write_text(path, render_page(recordings, title))


def write_replay(recordings: list[Any], out_dir: str | os.PathLike, meta: dict[str, Any] | None = None,
                 title: str | None = None) -> Path:
    """``OUT/replay.html`` and the marker ``OUT/replay.json`` (what it shows); returns the page."""
    out = Path(out_dir)
    page = write_page(recordings, out / PAGE, title)
    write_json(out / "replay.json", {
        "format": FORMAT, "version": VERSION, "era_version": __version__, "meta": meta or {},
        "page": PAGE, "page_bytes": page.stat().st_size, "page_sha256": file_sha256(page),
        "runs": [{"name": r.name, "steps": r.steps, "reached": r.meta.get("reached"), "seed": r.meta.get("seed"),
                  "method": r.meta.get("method"), "block": r.meta.get("block"), "index": r.meta.get("index")}
                 for r in recordings],
    })
    return page
