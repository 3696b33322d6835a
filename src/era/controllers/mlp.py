"""Parametric baselines as plain MLP policies on the fixed-width nearest-N observation.

BC and PPO both end up as an :class:`MLPPolicy`: input normalisation, dense layers, an output
scale, and the width of the observation they were trained on. Stored as a directory with
``policy.safetensors`` and a ``manifest.json`` (kind, version, observation width, hashes);
decisions run a float32 NumPy forward (no framework in the acting path, no pickle).
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from era import __version__
from era.artifacts.io import file_sha256, make_temp_dir, read_manifest, write_json
from era.controllers.base import Controller
from era.errors import DataFormatError, InputError
from era.world.actions import nominal_velocity, speed_clip
from era.world.config import NominalConfig, WorldConfig
from era.world.events import Observation, fixed_width, fixed_width_size

FORMAT, VERSION = "era-mlp-policy", 2  # 2: self-hashed manifest


@dataclass(frozen=True)
class MLPPolicy:
    """``out = scale · clip?(W_n act(… act(W_1 norm(x)) …))``: a residual action in m/s."""

    kind: str  # "bc" or "ppo"
    nearest: int
    goal_range: float | None  # goal offsets shortened to this length in the observation (m)
    activation: str  # "relu" or "tanh"
    obs_mean: np.ndarray
    obs_std: np.ndarray
    obs_clip: float  # normalised inputs are clipped to ±this (inf: no clip)
    weights: tuple[np.ndarray, ...]  # [in, out] each
    biases: tuple[np.ndarray, ...]
    out_clip: float  # raw outputs clipped to ±this before scaling (inf: none)
    out_scale: float
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def width(self) -> int:
        return fixed_width_size(self.nearest)

    def forward(self, x: np.ndarray) -> np.ndarray:
        """Residual actions [B,3] for fixed-width observations [B,width]."""
        h = np.clip((np.asarray(x, np.float32) - self.obs_mean) / self.obs_std, -self.obs_clip, self.obs_clip)
        act = np.tanh if self.activation == "tanh" else (lambda v: np.maximum(v, 0.0))
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = h @ w + b
            if i < len(self.weights) - 1:
                h = act(h)
        return np.clip(h, -self.out_clip, self.out_clip) * self.out_scale


def save_policy(policy: MLPPolicy, out: str | os.PathLike) -> Path:
    """Write the policy directory atomically."""
    from safetensors.numpy import save_file

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"model folder {out} is a file; choose another path")
    tmp = make_temp_dir(out)
    try:
        tensors = {"obs_mean": policy.obs_mean.astype(np.float32), "obs_std": policy.obs_std.astype(np.float32)}
        for i, (w, b) in enumerate(zip(policy.weights, policy.biases)):
            tensors[f"w{i}"], tensors[f"b{i}"] = w.astype(np.float32), b.astype(np.float32)
        save_file(tensors, str(tmp / "policy.safetensors"))
        manifest = {"format": FORMAT, "version": VERSION, "era_version": __version__, "kind": policy.kind,
                    "nearest": policy.nearest, "goal_range": policy.goal_range, "width": policy.width,
                    "activation": policy.activation,
                    "layers": len(policy.weights), "obs_clip": _finite_or_none(policy.obs_clip),
                    "out_clip": _finite_or_none(policy.out_clip), "out_scale": policy.out_scale, "meta": policy.meta,
                    "files": {"policy.safetensors": file_sha256(tmp / "policy.safetensors")}}
        write_json(tmp / "manifest.json", manifest)
        # keep training artefacts already in the destination (loss curves, SB3 files)
        if out.exists():
            for extra in out.iterdir():
                if extra.name not in ("policy.safetensors", "manifest.json") and not (tmp / extra.name).exists():
                    os.replace(extra, tmp / extra.name)
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _finite_or_none(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def load_policy(path: str | os.PathLike, kind: str | None = None, nearest: int | None = None) -> MLPPolicy:
    """Read and verify a policy directory; ``kind`` / ``nearest`` refuse a model of another kind or
    observation width."""
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    path = Path(path)
    m = read_manifest(path, FORMAT, VERSION, "policy")
    if kind is not None and m.get("kind") != kind:
        raise DataFormatError(f"{path}: a {m.get('kind')!r} model, expected {kind!r}")
    f = path / "policy.safetensors"
    if not f.is_file() or m.get("files", {}).get("policy.safetensors") != file_sha256(f):
        raise DataFormatError(f"{path}: policy.safetensors is missing or does not match its hash")
    try:
        t = load_file(str(f))
        n = int(m["layers"])
        weights = tuple(t[f"w{i}"] for i in range(n))
        biases = tuple(t[f"b{i}"] for i in range(n))
        policy = MLPPolicy(m["kind"], int(m["nearest"]), m["goal_range"], m["activation"], t["obs_mean"], t["obs_std"],
                           np.inf if m["obs_clip"] is None else float(m["obs_clip"]), weights, biases,
                           np.inf if m["out_clip"] is None else float(m["out_clip"]), float(m["out_scale"]),
                           m.get("meta", {}))
    except (SafetensorError, KeyError, TypeError, ValueError) as exc:
        raise DataFormatError(f"{path}: malformed policy ({exc})") from None
    if weights[0].shape[0] != policy.width or m.get("width") != policy.width or policy.obs_mean.shape != (policy.width,):
        raise DataFormatError(f"{path}: input width {weights[0].shape[0]} does not match nearest = {policy.nearest} "
                              f"(width {policy.width})")
    if weights[-1].shape[1] != 3:
        raise DataFormatError(f"{path}: output width {weights[-1].shape[1]}, expected 3")
    if nearest is not None and policy.nearest != nearest:
        raise InputError(f"{path}: trained on the nearest {policy.nearest} events (width {policy.width}); "
                         f"this setting needs nearest = {nearest} (width {fixed_width_size(nearest)})")
    return policy


class MLPController(Controller):
    """A parametric policy behind the Controller contract: ``clip(v_nominal + π(x), v_max)``.

    Like ERA (and exactly like the teacher), it adds no residual when the event list is empty:
    the policy is only asked about scenes with something in range.
    """

    def __init__(self, policy: MLPPolicy, name: str, nominal: NominalConfig | None = None,
                 v_max: float = WorldConfig().v_max):
        self.policy, self.name = policy, name
        self.nominal = nominal or NominalConfig()
        self.v_max = v_max

    def _act(self, obs: Observation) -> np.ndarray:
        residual = self.policy.forward(fixed_width(obs, self.policy.nearest, self.policy.goal_range)).astype(np.float64)
        residual *= obs.mask.any(axis=1, keepdims=True) if obs.mask.shape[1] else 0.0
        return speed_clip(nominal_velocity(obs.goal_delta, self.nominal) + residual, self.v_max)
