"""ERA checkpoints: one directory, everything a deployed controller needs, verified on load.

Layout::

    CKPT/manifest.json        format, version, latent dim, bank size, τ, SHA-256 of every file
    CKPT/encoder.safetensors  encoder + normalisation + imitation head (float32)
    CKPT/bank.npz             the knowledge bank
    CKPT/dynamics.npz         Ψ, Γ
    CKPT/config.json          the ERA and pretraining configs
    CKPT/scenes.npz           the event list behind every expert entry (era.retrieval.scenes; optional)
    CKPT/confidence.npz       the bank's confidence calibration (era.retrieval.confidence; optional: older
                              checkpoints have none, and their decisions carry no confidence)

The directory is written under a temporary name and renamed into place.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from era import __version__
from era.artifacts.io import file_sha256, load_arrays, make_temp_dir, read_manifest, save_arrays, write_json
from era.artifacts.outputs import check_output
from era.config import from_dict, to_dict
from era.errors import ConfigError, DataFormatError, InputError
from era.retrieval.bank import KnowledgeBank, read_index_file
from era.retrieval.calibration import refreshed
from era.retrieval.confidence import CAL_FILE, Calibration
from era.retrieval.config import ERAConfig, IndexConfig, PretrainConfig
from era.retrieval.dynamics import LatentDynamics
from era.retrieval.encoder import EncoderParams
from era.retrieval.scenes import SCENES_FILE, SceneStore

FORMAT = "era-checkpoint"
VERSION = 2  # 2: the manifest carries the hash of its own content
FILES = ("encoder.safetensors", "bank.npz", "dynamics.npz", "config.json")
#: ``auto_threshold`` stored by checkpoints of the fixed switch (exact below it, HNSW above); read
#: as today's default, from which ``auto`` measures (era.retrieval.index)
LEGACY_AUTO_THRESHOLD = 50000
INDEX_FILE = "index.npz"  # present when the bank uses a FAISS index


@dataclass
class Checkpoint:
    """The deployable model: encoder, bank, dynamics, settings, and free-form metadata."""

    encoder: EncoderParams
    bank: KnowledgeBank
    dynamics: LatentDynamics
    era: ERAConfig
    tau: float
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    meta: dict[str, Any] = field(default_factory=dict)
    """Provenance: e.g. refinement episodes, data set, training report."""
    scenes: SceneStore | None = field(default=None, repr=False, compare=False)
    """The stored scenes of the bank's entries (an :class:`era.retrieval.scenes.SceneStore`, read lazily;
    written as ``scenes.npz`` when it has any)."""
    calibration: Calibration | None = field(default=None, repr=False, compare=False)
    """The bank's confidence calibration (an :class:`era.retrieval.confidence.Calibration`; None: none, so no
    confidence and no coverage fallback). Recomputed on save when the bank, Ψ, Γ or τ changed."""
    compiled: Any = field(default=None, init=False, repr=False, compare=False)
    """The decision's compiled pass, prepared from this checkpoint on first use (:func:`era.retrieval.compiled.prepared`,
    which makes it again when the encoder, bank, dynamics, calibration or τ it was made from changed)."""


def save(ckpt: Checkpoint, out: str | os.PathLike,
         extras: dict[str, Callable[[Path], Any]] | None = None) -> Path:
    """Write ``ckpt`` as a directory, atomically replacing any previous checkpoint at ``out``
    (anything else there is refused: see :func:`era.artifacts.outputs.check_output`).

    ``extras`` maps further file names to writers ``write(path)``; they are hashed in the
    manifest and verified on load like the rest (e.g. refinement state).
    """
    from safetensors.numpy import save_file

    out = check_output(out, "pretrain", force=True, flag="checkpoint folder")
    tmp = make_temp_dir(out)
    try:
        save_file(ckpt.encoder.as_dict(), str(tmp / "encoder.safetensors"),
                  # one key: safetensors writes a metadata map in arbitrary order, and the file's
                  # bytes (hashed in the manifest) must not depend on it
                  metadata={"era": f"{FORMAT}/{VERSION}"})
        ckpt.bank.save(tmp / "bank.npz")
        save_arrays(tmp / "dynamics.npz", "latent-dynamics", 1, {"psi": ckpt.dynamics.psi, "gamma": ckpt.dynamics.gamma})
        write_json(tmp / "config.json", {"era": to_dict(ckpt.era), "pretrain": to_dict(ckpt.pretrain), "meta": ckpt.meta})
        extras = dict(extras or {})
        if ckpt.calibration is not None:
            # the saved checkpoint is calibrated for the bank it holds; the caller's object is left as it
            # is (a refinement run recalibrates on its own cadence, whatever its checkpoints)
            extras.setdefault(CAL_FILE, refreshed(ckpt.calibration, ckpt.bank, ckpt.dynamics, ckpt.tau,
                                                  ckpt.era).save)
        if ckpt.scenes is not None and ckpt.scenes.has_file:
            extras.setdefault(SCENES_FILE, ckpt.scenes.save)
        if ckpt.bank.save_index(tmp / INDEX_FILE) is not None:
            extras[INDEX_FILE] = lambda path: None  # written above; hashed with the rest
        for name, write in extras.items():
            write(tmp / name)
        manifest = {
            "format": FORMAT, "version": VERSION, "era_version": __version__,
            "latent_dim": ckpt.encoder.latent_dim, "bank_size": len(ckpt.bank), "tau": float(ckpt.tau),
            "files": {name: file_sha256(tmp / name) for name in (*FILES, *extras)},
        }
        write_json(tmp / "manifest.json", manifest)
        old = None
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, old)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def load(path: str | os.PathLike, backend: str | None = None) -> Checkpoint:
    """Read and verify a checkpoint directory; any mismatch raises DataFormatError."""
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    path = Path(path)
    manifest = read_manifest(path, FORMAT, VERSION, "checkpoint")
    files = manifest.get("files", {})
    for name in (*FILES, *(n for n in files if n not in FILES)):
        f = path / name
        if not f.is_file():
            raise DataFormatError(f"{path}: missing {name}")
        if files.get(name) != file_sha256(f):
            raise DataFormatError(f"{path}: {name} does not match its hash in the manifest (corrupted or edited)")
    dim = manifest.get("latent_dim")
    try:
        encoder = EncoderParams.from_dict(load_file(str(path / "encoder.safetensors")))
        if encoder.latent_dim != dim:
            raise DataFormatError(f"{path}: encoder latent dimension {encoder.latent_dim}, manifest says {dim}")
        cfg = json.loads((path / "config.json").read_text())
        era = from_dict(ERAConfig, {"verify": False, **cfg["era"]})  # checkpoints from before the check fly as they did
        if backend is not None:
            era = from_dict(ERAConfig, {"verify": False, **cfg["era"], "backend": backend})
        if era.index.auto_threshold == LEGACY_AUTO_THRESHOLD:  # the former default: "HNSW from 50,000"
            era = replace(era, index=replace(era.index, auto_threshold=IndexConfig().auto_threshold))
        pretrain = from_dict(PretrainConfig, cfg["pretrain"])
        index_meta = read_index_file(path / INDEX_FILE)[1] if INDEX_FILE in files else {}
        bank = KnowledgeBank.load(path / "bank.npz", era.backend, dim=dim, index=era.index,
                                  auto_choice=index_meta.get("auto"))  # auto: the cached choice, no measuring
        if index_meta.get("backend") == bank.backend:
            bank.load_index(path / INDEX_FILE)
        dyn, _ = load_arrays(path / "dynamics.npz", "latent-dynamics", 1)
        dynamics = LatentDynamics(dyn["psi"].astype(np.float32), dyn["gamma"].astype(np.float32))
    except (SafetensorError, KeyError, InputError, ConfigError, json.JSONDecodeError) as exc:
        raise DataFormatError(f"{path}: malformed checkpoint ({exc})") from None
    if dynamics.psi.shape != (dim, dim) or dynamics.gamma.shape != (dim, 3):
        raise DataFormatError(f"{path}: dynamics shapes {dynamics.psi.shape}, {dynamics.gamma.shape} do not fit dim {dim}")
    if len(bank) != manifest.get("bank_size"):
        raise DataFormatError(f"{path}: bank holds {len(bank)} entries, manifest says {manifest.get('bank_size')}")
    tau = manifest.get("tau")
    if not (isinstance(tau, (int, float)) and tau > 0):
        raise DataFormatError(f"{path}: tau {tau!r} is not a positive number")
    calibration = Calibration.load(path / CAL_FILE) if CAL_FILE in files else None
    return Checkpoint(encoder, bank, dynamics, era, float(tau), pretrain, cfg.get("meta", {}), SceneStore.attach(path),
                      calibration)
