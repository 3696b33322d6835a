"""A refinement run's checkpoints (``RUN/ep000``, ``RUN/ep100`` …), the state beside each, and
resuming: a killed run goes on from its last checkpoint and reproduces the uninterrupted run exactly."""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from era.artifacts.io import load_arrays, save_arrays
from era.artifacts.translog import TransitionLog
from era.controllers.era import coverage_teacher
from era.retrieval import checkpoint as ckpt_io
from era.retrieval.calibration import refreshed
from era.retrieval.checkpoint import Checkpoint
from era.retrieval.confidence import Calibration
from era.retrieval.index_match import decision_match
from era.train.refine.config import RefineConfig

STATE_FILE = "refine_state.npz"
#: The coverage calibration the run flies with (``RefineConfig.recalibrate_every``), beside each run checkpoint.
FLIGHT_CALIBRATION_FILE = "refine_calibration.npz"
STATE_KIND, STATE_VERSION = "refine-state", 1


@dataclass
class RefineState:
    """Everything besides the checkpoint that the next episode depends on."""

    episodes_done: int = 0
    total_steps: int = 0
    recent: list[float] = field(default_factory=list)
    window_z: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    window_a: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    window_zn: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))

    def recent_success(self, n: int) -> float:
        tail = self.recent[-n:]
        return float(np.mean(tail)) if tail else 0.0

    def save(self, path: Path) -> None:
        save_arrays(path, STATE_KIND, STATE_VERSION,
                    {"window_z": self.window_z, "window_a": self.window_a, "window_zn": self.window_zn,
                     "recent": np.asarray(self.recent, np.float64)},
                    {"episodes_done": self.episodes_done, "total_steps": self.total_steps})

    @classmethod
    def load(cls, path: Path) -> "RefineState":
        arrays, meta = load_arrays(path, STATE_KIND, STATE_VERSION)
        return cls(int(meta["episodes_done"]), int(meta["total_steps"]), arrays["recent"].tolist(),
                   arrays["window_z"], arrays["window_a"], arrays["window_zn"])


def with_reliability_gate(ckpt: Checkpoint, cfg: RefineConfig) -> Checkpoint:
    """``ckpt`` whose ERA gates out candidates below ``cfg.reliability_gate`` (0: none, the paper's)."""
    ckpt.era = replace(ckpt.era, reliability_floor=float(cfg.reliability_gate))
    return ckpt


def checkpoint_name(ep: int) -> str:
    """``RUN/ep000``, ``RUN/ep100``, …: a run's checkpoint after ``ep`` episodes."""
    return f"ep{ep:03d}"


def save_run_checkpoint(run: Path, ckpt: Checkpoint, state: RefineState) -> Path:
    """``RUN/epNNN``: the checkpoint (its calibration refreshed for its own bank, as any saved
    checkpoint), the run state, and the calibration the run is flying with (so that a resumed run
    flies on exactly as an uninterrupted one)."""
    ckpt.meta = {**ckpt.meta, "refinement_episodes": state.episodes_done}
    extras = {STATE_FILE: state.save}
    if ckpt.calibration is not None:
        extras[FLIGHT_CALIBRATION_FILE] = ckpt.calibration.save
    return ckpt_io.save(ckpt, run / checkpoint_name(state.episodes_done), extras=extras)


def recalibrate(ckpt: Checkpoint, cfg: RefineConfig, episodes_done: int) -> None:
    """Every ``cfg.recalibrate_every`` episodes, the coverage calibration of the grown bank (same seed)."""
    if ckpt.calibration is not None and cfg.recalibrate_every and episodes_done % cfg.recalibrate_every == 0:
        ckpt.calibration = refreshed(ckpt.calibration, ckpt.bank, ckpt.dynamics, ckpt.tau, ckpt.era)


def latest_checkpoint(run: Path) -> Path | None:
    """The run's checkpoint with the most episodes (None: it has none yet)."""
    found = sorted((p for p in run.glob("ep[0-9][0-9][0-9]*") if (p / "manifest.json").is_file()),
                   key=lambda p: int(p.name[2:]))
    return found[-1] if found else None


def start_or_resume(source: str | os.PathLike, cfg: RefineConfig, run: Path,
                    log: TransitionLog) -> tuple[Checkpoint, RefineState]:
    """The checkpoint and state the run goes on from: the source checkpoint at episode 0 (written as
    ``RUN/ep000``), or the run's last checkpoint with the calibration it was flying with; the log is
    cut back to the episodes that checkpoint has seen (and those it keeps are verified)."""
    latest = latest_checkpoint(run)
    if latest is None:
        ckpt = with_reliability_gate(ckpt_io.load(source), cfg)
        # a bank that doubles re-chooses its index by decisions
        ckpt.bank.match = decision_match(ckpt, coverage_teacher(ckpt.era))
        state = RefineState(window_z=np.zeros((0, ckpt.encoder.latent_dim), np.float32),
                            window_zn=np.zeros((0, ckpt.encoder.latent_dim), np.float32))
        log.truncate(0)
        save_run_checkpoint(run, ckpt, state)
        return ckpt, state
    ckpt = ckpt_io.load(latest)
    ckpt.bank.match = decision_match(ckpt, coverage_teacher(ckpt.era))
    state = RefineState.load(latest / STATE_FILE)
    if (latest / FLIGHT_CALIBRATION_FILE).is_file():  # the calibration the run was flying with
        ckpt.calibration = Calibration.load(latest / FLIGHT_CALIBRATION_FILE)
    log.truncate(state.episodes_done)
    log.verify()  # the episodes the resumed run keeps must be intact
    return ckpt, state
