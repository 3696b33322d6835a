"""``era validate`` (the paper's Fig. 3): latent transition fidelity and contraction on a
held-out seeded episode with a frozen checkpoint.

On every step whose decision retrieved (``z_t ≠ 0``), the one-step prediction
``ẑ_{t+1} = Ψ z_t + Γ a_t`` is compared with the encoded successor ``z_{t+1}``:
``MSE`` is the mean squared error per latent dimension, the explained variance is
``1 − MSE / σ²`` with ``σ²`` the per-dimension variance of all the episode's latents (the
paper's "global latent variance"), and ``ΔV_t = ‖z_{t+1}‖² − ‖z_t‖²`` is the energy trace.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from era.artifacts.io import write_json
from era.artifacts.plots import pyplot, save_figure
from era.controllers.era import ERAController
from era.eval.config import BenchConfig
from era.eval.protocol import make_episode
from era.retrieval.checkpoint import Checkpoint
from era.retrieval.encoder import encode
from era.world.events import observe
from era.world.rollout import run_episode


@dataclass(frozen=True)
class Validation:
    steps: int
    transitions: int
    mse: float | None
    latent_variance: float | None
    explained_variance: float | None
    per_step_mse: np.ndarray
    energy: np.ndarray  # V(z_t) for every step (0 where no event)
    delta_v: np.ndarray  # ΔV_t for every step
    negative_delta_v_fraction: float | None

    def summary(self) -> dict[str, Any]:
        return {"steps": self.steps, "transitions": self.transitions, "mse": self.mse,
                "latent_variance": self.latent_variance, "explained_variance": self.explained_variance,
                "negative_delta_v_fraction": self.negative_delta_v_fraction}


def validate(ckpt: Checkpoint, block: str = "extreme", seed: int = 12345, max_steps: int = 2000) -> Validation:
    """Run the frozen controller on one held-out episode and measure its latent model.

    ``seed`` (default apart from the benchmark's 0) picks the episode: the first episode of
    ``block`` under that protocol seed.
    """
    cfg = BenchConfig(seed=seed, max_steps=max_steps)
    world, ep_seed, kwargs = make_episode(cfg, block, 0)
    ctrl = ERAController(ckpt)
    zs: list[np.ndarray] = []
    acts: list[np.ndarray] = []
    on: list[bool] = []
    zero = np.zeros(ckpt.encoder.latent_dim, np.float32)

    def record(t, obs, cmd, out):
        dec = ctrl.last_decision
        hit = len(dec.rows) == 1
        zs.append(dec.z[0] if hit else zero)
        acts.append(dec.residual[0])
        on.append(hit)

    rec = run_episode(world, ctrl, ep_seed, on_step=record, **kwargs)
    final = observe(world.state, cfg.events)
    zs.append(encode(ckpt.encoder, final)[0] if final.mask.any() else zero)
    z = np.array(zs, np.float64)
    a = np.array(acts, np.float64)
    mask = np.array(on, bool)
    pred = z[:-1] @ ckpt.dynamics.psi.T.astype(np.float64) + a @ ckpt.dynamics.gamma.T.astype(np.float64)
    err = ((pred - z[1:]) ** 2).mean(axis=1)
    energy = (z ** 2).sum(axis=1)
    dv = energy[1:] - energy[:-1]
    n = int(mask.sum())
    mse = float(err[mask].mean()) if n else None
    var = float(z[:-1][mask].var(axis=0).mean()) if n > 1 else None
    ev = 1.0 - mse / var if (mse is not None and var) else None
    return Validation(rec.steps, n, mse, var, ev, np.where(mask, err, np.nan), energy[:-1], dv,
                      float((dv[mask] < 0).mean()) if n else None)


def plot_validation(v: Validation, path: str | os.PathLike) -> Path:
    """Fig. 3: the one-step prediction error (A) and the latent energy with its increments (B)."""
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 3.8))
    t = np.arange(v.steps)
    a1.plot(t, v.per_step_mse, lw=0.8)
    if v.mse is not None:
        a1.axhline(v.mse, color="black", ls="--", label=f"mean MSE {v.mse:.4g}")
    if v.latent_variance is not None:
        a1.axhline(v.latent_variance, color="gray", ls=":", label=f"latent variance {v.latent_variance:.4g}")
    a1.set_title("(A) one-step latent prediction error")
    a1.set_xlabel("step (dt = 0.05 s)")
    a1.set_ylabel("MSE per latent dimension (latent units²)")
    a1.legend(fontsize=8)
    a2.plot(t, v.energy, lw=0.8, label="V(z_t) = ‖z_t‖²")
    a2.bar(t, v.delta_v, width=1.0, color=np.where(v.delta_v < 0, "tab:green", "tab:red"), alpha=0.6, label="ΔV_t")
    a2.axhline(0, color="black", lw=0.5)
    a2.set_title("(B) latent energy and its increments")
    a2.set_xlabel("step (dt = 0.05 s)")
    a2.set_ylabel("V(z) = ‖z‖², ΔV (latent units²)")
    a2.legend(fontsize=8)
    fig.suptitle("latent transition fidelity and contraction on a held-out episode", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def write_validation(v: Validation, out_dir: str | os.PathLike, meta: dict[str, Any]) -> None:
    out = Path(out_dir)
    write_json(out / "validate.json", {"format": "era-validate", "version": 1, "meta": meta, **v.summary(),
                                       "delta_v": v.delta_v.tolist(), "energy": v.energy.tolist()})
    plot_validation(v, out / "validate.png")
