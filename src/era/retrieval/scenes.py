"""The stored scene behind a bank entry: the event list the expert or ERA saw when the entry was made.

A bank entry keeps its provenance ``(source, episode, step)`` but not its event list. To show
*what* a retrieved entry remembers, two stores answer ``scene(source, episode, step)``:

* **expert entries**: ``CKPT/scenes.npz`` (kind ``era-scenes``), written at pretraining beside
  the bank, one event list per engaged expert pair, keyed by the pair's episode and step in
  the data set (the data set itself is not in the checkpoint). It is hashed in the manifest
  like every checkpoint file, and refinement carries it into every ``RUN/epNNN``.
* **online entries**: ``RUN/transitions.sqlite`` beside a refinement checkpoint ``RUN/epNNN``,
  whose ``transitions`` table holds ``E_t`` of every refinement step (an online entry's step
  is the decision it remembers); each episode is verified against its hash when first read.

Columns of ``scenes.npz`` (N entries, E events in all)::

    source   [N]    int8     bank source code (0: expert)
    episode  [N]    int32    data-set episode of the pair
    step     [N]    int32    step of the pair in its episode
    offsets  [N+1]  int64    events[offsets[i]:offsets[i+1]] is entry i's list
    events   [E,7]  float32  type code, Δp (m), Δv (m/s) of each event, nearest first
    context  [N,6]  float32  ego velocity (m/s) and goal offset (m) of the list

A scene that neither store holds (a checkpoint from before this file, a refinement log moved
away) is ``None``: callers show "not available", never a guess.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from era.artifacts.io import load_arrays, save_arrays
from era.artifacts.translog import TransitionLog
from era.errors import DataFormatError
from era.retrieval.bank import ONLINE_SOURCES, SOURCE_EXPERT
from era.world.events import EGO_VEL, GOAL, REL_POS, REL_VEL, TYPE

SCENES_FILE = "scenes.npz"
KIND, VERSION = "era-scenes", 1
LOG_FILE = "transitions.sqlite"  # a refinement run's log, beside its checkpoints


class Scene(dict):
    """One stored event list: ``events [n,7]`` (type, Δp, Δv), ``context [6]`` (v_ego, Δg) and where it came from."""


class SceneStore:
    """Event lists of bank entries by provenance; loaded lazily from a checkpoint directory.

    Args:
        arrays: the columns above (``None``: read ``directory/scenes.npz`` on first use).
        directory: the checkpoint directory (for the lazy file and a refinement run's log).
    """

    def __init__(self, arrays: dict[str, np.ndarray] | None = None, directory: str | os.PathLike | None = None):
        self._arrays = arrays
        self.directory = None if directory is None else Path(directory)
        self._index: dict[tuple[int, int, int], int] | None = None
        self._online: dict[int, list[np.ndarray] | None] = {}

    # -- building and files -------------------------------------------------------------------

    @classmethod
    def from_dataset(cls, dataset: Any, indices: np.ndarray) -> "SceneStore":
        """The expert pairs ``indices`` of an :class:`~era.train.dataset.ExpertDataset` (the bank's entries)."""
        idx = np.asarray(indices, dtype=np.int64)
        lo, hi = dataset.offsets[idx], dataset.offsets[idx + 1]
        counts = hi - lo
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        rows = np.repeat(lo - offsets[:-1], counts) + np.arange(offsets[-1])
        ctx = np.concatenate([dataset.ego_velocity[idx], dataset.goal[idx] - dataset.ego_position[idx]], axis=1)
        return cls({
            "source": np.full(len(idx), SOURCE_EXPERT, dtype=np.int8),
            "episode": np.asarray(dataset.episode[idx], dtype=np.int32),
            "step": np.asarray(dataset.step[idx], dtype=np.int32), "offsets": offsets,
            "events": _columns(dataset.events[rows]), "context": ctx.astype(np.float32),
        })

    @classmethod
    def attach(cls, directory: str | os.PathLike) -> "SceneStore":
        """The store of a checkpoint directory, read on first use (nothing is read here)."""
        return cls(None, directory)

    @property
    def has_file(self) -> bool:
        """Whether this store has expert scenes to write (in memory, or a file to copy)."""
        return self._arrays is not None or (self.directory is not None and (self.directory / SCENES_FILE).is_file())

    def save(self, path: str | os.PathLike) -> Path:
        """Write the expert scenes to ``path`` (a verified file is copied as it is)."""
        path = Path(path)
        if self._arrays is None and self.directory is not None and (self.directory / SCENES_FILE).is_file():
            shutil.copyfile(self.directory / SCENES_FILE, path)
            return path
        return save_arrays(path, KIND, VERSION, self._load(), {"entries": int(len(self._load()["source"]))})

    def _load(self) -> dict[str, np.ndarray]:
        if self._arrays is None:
            f = None if self.directory is None else self.directory / SCENES_FILE
            if f is not None and f.is_file():
                self._arrays, _ = load_arrays(f, KIND, VERSION)
            else:
                self._arrays = {"source": np.zeros(0, np.int8), "episode": np.zeros(0, np.int32),
                                "step": np.zeros(0, np.int32), "offsets": np.zeros(1, np.int64),
                                "events": np.zeros((0, 7), np.float32), "context": np.zeros((0, 6), np.float32)}
        return self._arrays

    def __len__(self) -> int:
        return int(len(self._load()["source"]))

    # -- look-up ---------------------------------------------------------------------------------

    def scene(self, source: int, episode: int, step: int) -> Scene | None:
        """The event list behind an entry of provenance ``(source, episode, step)``, or ``None``."""
        if int(source) in ONLINE_SOURCES:  # every online label: the visited state in the run's log
            return self._online_scene(int(episode), int(step))
        a = self._load()
        if self._index is None:
            self._index = {(int(s), int(e), int(t)): i for i, (s, e, t) in
                           enumerate(zip(a["source"].tolist(), a["episode"].tolist(), a["step"].tolist()))}
        i = self._index.get((int(source), int(episode), int(step)))
        if i is None:
            return None
        lo, hi = int(a["offsets"][i]), int(a["offsets"][i + 1])
        return Scene(events=a["events"][lo:hi], context=a["context"][i], origin=f"{SCENES_FILE} of the checkpoint")

    def _online_scene(self, episode: int, step: int) -> Scene | None:
        if self.directory is None:
            return None
        log = self.directory.parent / LOG_FILE
        if episode not in self._online:
            self._online[episode] = None
            if log.is_file():
                try:
                    with TransitionLog(log) as tl:
                        self._online[episode] = [np.asarray(e) for e in tl.transitions(episode)["events"]]
                except DataFormatError:
                    self._online[episode] = None
        lists = self._online[episode]
        if lists is None or not 0 <= step < len(lists):
            return None
        ev = lists[step]
        ctx = (np.concatenate([ev[0, EGO_VEL], ev[0, GOAL]]) if len(ev) else np.zeros(6)).astype(np.float32)
        return Scene(events=_columns(ev), context=ctx, origin=f"{LOG_FILE} of the refinement run, episode {episode}")


def _columns(events: np.ndarray) -> np.ndarray:
    """[n,13] events -> [n,7] float32: type, Δp, Δv."""
    ev = np.asarray(events, dtype=np.float32).reshape(-1, 13)
    return np.concatenate([ev[:, TYPE : TYPE + 1], ev[:, REL_POS], ev[:, REL_VEL]], axis=1).astype(np.float32)
