"""Offline stage of ERA (Algorithm 1, lines 1–2): pretrain the encoder, build the bank, fit Ψ, Γ.

The encoder is trained with ``λ_m L_metric + λ_i L_imitation``:

* ``L_imitation = ‖head(z) − a*‖²`` (the teacher's residual action);
* ``L_metric = | ‖z_i − z_j‖ − D_phys(E_i, E_j) |`` over random pairs of a batch, plus the same
  against the empty list (``z(∅) = 0``), so that ``‖z‖`` tracks how threatening a scene is.

``D_phys`` is :mod:`era.train.dphys`'s. The curves are written by :mod:`era.train.curves`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from era.artifacts.io import write_json
from era.controllers.era import coverage_teacher
from era.errors import InputError
from era.retrieval.bank import SOURCE_EXPERT, KnowledgeBank
from era.retrieval.calibration import calibrate, event_ranges
from era.retrieval.checkpoint import Checkpoint
from era.retrieval.condense import condense
from era.retrieval.config import PretrainConfig
from era.retrieval.dynamics import fit_dynamics
from era.retrieval.encoder import EncoderParams, encode_arrays
from era.retrieval.index_match import decision_match
from era.retrieval.scenes import SceneStore
from era.train.curves import write_curves
from era.train.dataset import ExpertDataset, subset_episodes
from era.train.dphys import dphys, dphys_descriptors
from era.world.actions import nominal_velocity, speed_clip
from era.world.events import Observation
from era.world.successor import kinematic_successor

# -- the torch model -------------------------------------------------------------------------


def _model(cfg: PretrainConfig, mean: np.ndarray, std: np.ndarray):
    import torch
    from torch import nn

    class DeepSets(nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
            self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))
            h, d = cfg.hidden, cfg.latent_dim
            self.phi = nn.Sequential(nn.Linear(13, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU())
            self.rho = nn.Sequential(nn.Linear(h, h), nn.ReLU(), nn.Linear(h, d))
            self.head = nn.Sequential(nn.Linear(d, h), nn.ReLU(), nn.Linear(h, 3))

        def forward(self, events, mask):
            x = (events - self.mean) / self.std
            pooled = (self.phi(x) * mask.unsqueeze(-1)).sum(1)
            return self.rho(pooled) - self.rho(torch.zeros_like(pooled[:1]))

    return DeepSets()


def export(model) -> EncoderParams:
    """The trained torch model as NumPy float32 parameters (weights transposed to [in, out])."""
    def lin(layer):
        return layer.weight.detach().numpy().T.copy(), layer.bias.detach().numpy().copy()

    (pw1, pb1), (pw2, pb2) = lin(model.phi[0]), lin(model.phi[2])
    (rw1, rb1), (rw2, rb2) = lin(model.rho[0]), lin(model.rho[2])
    (hw1, hb1), (hw2, hb2) = lin(model.head[0]), lin(model.head[2])
    return EncoderParams.from_dict({
        "norm_mean": model.mean.numpy(), "norm_std": model.std.numpy(), "phi_w1": pw1, "phi_b1": pb1,
        "phi_w2": pw2, "phi_b2": pb2, "rho_w1": rw1, "rho_b1": rb1, "rho_w2": rw2, "rho_b2": rb2,
        "head_w1": hw1, "head_b1": hb1, "head_w2": hw2, "head_b2": hb2,
    })


@dataclass(frozen=True)
class PretrainResult:
    encoder: EncoderParams
    history: list[dict[str, float]]
    """Per epoch: train / held-out total, metric and imitation losses."""
    report: dict[str, Any]


def split_episodes(dataset: ExpertDataset, holdout: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Engaged pair indices (train, held-out), split by episode."""
    engaged = np.nonzero(dataset.counts > 0)[0]
    episodes = np.unique(dataset.episode[engaged])
    if len(episodes) < 2:
        raise InputError(f"data set: at least 2 goal-reaching episodes are needed for a held-out split, got {len(episodes)}")
    rng = np.random.default_rng(seed)
    n_hold = min(len(episodes) - 1, max(1, int(round(holdout * len(episodes)))))
    held = set(rng.permutation(episodes)[:n_hold].tolist())
    is_held = np.isin(dataset.episode[engaged], list(held))
    return engaged[~is_held], engaged[is_held]


def pretrain_encoder(dataset: ExpertDataset, cfg: PretrainConfig | None = None, progress: bool = True) -> PretrainResult:
    """Train the DeepSets encoder on the engaged pairs of ``dataset``; seeded and repeatable."""
    import torch
    from tqdm import tqdm

    cfg = cfg or PretrainConfig()
    if len(dataset) == 0:
        raise InputError("data set: it holds no pairs")
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    train_idx, held_idx = split_episodes(dataset, cfg.holdout, cfg.seed)
    obs = dataset.observations(np.concatenate([train_idx, held_idx]))
    n_train = len(train_idx)
    ent, ctx = dphys_descriptors(obs.events, obs.mask, cfg)
    valid = obs.events[obs.mask]
    mean = valid.mean(axis=0)
    std = np.maximum(valid.std(axis=0), 1e-3)
    T = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    ev, mk = T(obs.events), T(obs.mask)
    act = T(dataset.action[np.concatenate([train_idx, held_idx])])
    ent_t, ctx_t = T(ent), T(ctx)
    model = _model(cfg, mean, std)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    held = torch.arange(n_train, len(act))
    held_pair = held[torch.randperm(len(held), generator=gen)]

    def losses(idx, partner):
        z = model(ev[idx], mk[idx])
        zp = model(ev[partner], mk[partner])
        imit = ((model.head(z) - act[idx]) ** 2).sum(-1).mean()
        lat = ((z - zp) ** 2).sum(-1).add(1e-12).sqrt()
        target = dphys(ent_t[idx], ctx_t[idx], ent_t[partner], ctx_t[partner])
        anchor = (z ** 2).sum(-1).add(1e-12).sqrt() - (ent_t[idx] ** 2).sum(-1).sqrt()
        metric = 0.5 * ((lat - target).abs().mean() + anchor.abs().mean())
        return cfg.lambda_metric * metric + cfg.lambda_imitation * imit, metric, imit

    history = []
    bar = tqdm(range(cfg.epochs), desc="pretrain", unit="epoch", disable=not progress, dynamic_ncols=True)
    for epoch in bar:
        model.train()
        perm = torch.randperm(n_train, generator=gen)
        tot = met = imi = 0.0
        nb = 0
        for start in range(0, n_train, cfg.batch_size):
            idx = perm[start : start + cfg.batch_size]
            partner = idx[torch.randperm(len(idx), generator=gen)]
            loss, metric, imit = losses(idx, partner)
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot, met, imi, nb = tot + loss.item(), met + metric.item(), imi + imit.item(), nb + 1
        model.eval()
        with torch.no_grad():
            h_tot, h_met, h_imi = (x.item() for x in losses(held, held_pair))
        row = {"epoch": epoch + 1, "train_loss": tot / nb, "train_metric": met / nb, "train_imitation": imi / nb,
               "heldout_loss": h_tot, "heldout_metric": h_met, "heldout_imitation": h_imi}
        history.append(row)
        bar.set_postfix(train=f"{row['train_loss']:.4f}", heldout=f"{h_tot:.4f}")
    bar.close()
    params = export(model)
    # correlation of latent distances and D_phys on held-out pairs
    hz = encode_arrays(params, obs.events[n_train:], obs.mask[n_train:])
    rng = np.random.default_rng(cfg.seed + 1)
    m = len(hz)
    i, j = rng.integers(0, m, min(20000, m * m)), rng.integers(0, m, min(20000, m * m))
    keep = i != j
    i, j = i[keep], j[keep]
    lat = np.linalg.norm(hz[i] - hz[j], axis=1)
    phys = dphys(ent[n_train:][i], ctx[n_train:][i], ent[n_train:][j], ctx[n_train:][j])
    corr = float(np.corrcoef(lat, phys)[0, 1]) if len(lat) > 2 and lat.std() > 0 and phys.std() > 0 else None
    report = {"train_pairs": n_train, "heldout_pairs": m, "final": history[-1],
              "heldout_latent_dphys_pearson": corr, "heldout_pairs_for_correlation": int(len(lat))}
    return PretrainResult(params, history, report)


# -- the bank and the dynamics -----------------------------------------------------------------


def encode_in_chunks(params: EncoderParams, obs: Observation, chunk: int = 4096) -> np.ndarray:
    return np.concatenate([encode_arrays(params, obs.events[s : s + chunk], obs.mask[s : s + chunk])
                           for s in range(0, obs.batch_size, chunk)] or [np.zeros((0, params.latent_dim), np.float32)])


def expert_bank(dataset: ExpertDataset, params: EncoderParams, cfg: PretrainConfig,
                indices: np.ndarray | None = None) -> KnowledgeBank:
    """The bank of expert entries: every engaged pair (or ``indices``), ``z_next`` from the
    one-step kinematic update of its event list under the teacher's command."""
    idx = np.nonzero(dataset.counts > 0)[0] if indices is None else np.asarray(indices)
    obs = dataset.observations(idx)
    z = encode_in_chunks(params, obs)
    command = speed_clip(nominal_velocity(obs.goal_delta, cfg.era.nominal) + dataset.action[idx], cfg.world.v_max)
    nxt = kinematic_successor(obs, command, cfg.world.dt, cfg.world.a_max, cfg.events.sensing_radius)
    z_next = encode_in_chunks(params, nxt)
    # ``auto`` chooses its index once the checkpoint can decide (build_checkpoint): exact until then
    bank = KnowledgeBank(params.latent_dim, "exact" if cfg.era.backend == "auto" else cfg.era.backend)
    bank.add(z, dataset.action[idx], z_next, SOURCE_EXPERT, dataset.episode[idx], dataset.step[idx])
    return bank


def bank_tau(bank: KnowledgeBank, seed: int = 0, sample: int = 2000) -> float:
    """Median squared distance from an entry to its nearest other entry (on a sample)."""
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(bank), min(sample, len(bank)), replace=False)
    d, _ = bank.search(bank.z[pick], min(2, len(bank)))
    return float(max(np.median(d[:, -1]), 1e-6))


def build_checkpoint(dataset: ExpertDataset, cfg: PretrainConfig | None = None, progress: bool = True,
                     fraction: float = 1.0) -> tuple[Checkpoint, PretrainResult]:
    """Pretrain, build the expert bank, fit Ψ, Γ: a ready-to-deploy ERA-0 checkpoint.

    ``fraction`` keeps a seeded share of the data set's episodes (the paper's 25 % / 50 % rows).
    """
    cfg = cfg or PretrainConfig()
    if not (0.0 < fraction <= 1.0):
        raise InputError(f"fraction: expected a value in (0, 1], got {fraction!r}")
    ds = dataset if fraction == 1.0 else subset_episodes(dataset, fraction, cfg.seed)
    result = pretrain_encoder(ds, cfg, progress)
    bank = expert_bank(ds, result.encoder, cfg)
    dyn = fit_dynamics(bank.z, bank.action, bank.z_next, cfg.ridge)
    tau = bank_tau(bank, cfg.seed) if cfg.era.tau_from_bank else cfg.era.tau
    entries = np.nonzero(ds.counts > 0)[0]  # the bank's pairs
    pairs = len(bank)
    if cfg.bank_every > 1:  # Ψ, Γ and τ from every pair; the bank holds one entry per run of steps
        bank, kept = condense(bank, cfg.bank_every, cfg.bank_merge_latent)
        entries = entries[kept]
    dv = dyn.energy_change(bank.z, bank.action[:, None, :])[:, 0]
    psi_sv = np.linalg.svd(dyn.psi.astype(np.float64), compute_uv=False)
    fit_res = bank.z_next - (bank.z @ dyn.psi.T + bank.action @ dyn.gamma.T)
    calibration = calibrate(bank, dyn, tau, cfg.era, cfg.seed, event_ranges(ds.events)) if len(bank) >= 2 else None
    report = {
        **result.report, "bank_size": len(bank), "bank_pairs": pairs,
        "bank_ratio": len(bank) / max(pairs, 1), "bank_every": cfg.bank_every, "bank_merge_latent": cfg.bank_merge_latent,
        "tau": tau, "fraction": fraction,
        "psi_max_singular_value": float(psi_sv.max()),
        "dynamics_one_step_mse": float((fit_res ** 2).sum(1).mean()),
        "latent_variance": float(bank.z.var(axis=0).sum()),
        "bank_own_action_rejected_fraction": float((dv >= 0).mean()),
        "confidence_calibration": None if calibration is None else calibration.summary(),
    }
    ckpt = Checkpoint(result.encoder, bank, dyn, cfg.era, tau, cfg,
                      {"refinement_episodes": 0, "pretrain": report},
                      scenes=SceneStore.from_dataset(ds, entries),
                      calibration=calibration)
    if cfg.era.backend == "auto":  # the cheapest index whose decisions are exact search's
        choice = bank.choose_auto(decision_match(ckpt, coverage_teacher(ckpt.era)))
        report["index_choice"] = choice or {"backend": "exact", "criterion": "below the auto threshold"}
    return ckpt, PretrainResult(result.encoder, result.history, report)


# -- outputs -------------------------------------------------------------------------------------


def write_loss_curves(history: list[dict[str, float]], out_dir: str | os.PathLike) -> tuple[Path, Path]:
    """``pretrain_losses.csv`` and ``pretrain_losses.png`` in ``out_dir``."""
    return write_curves(history, out_dir, "pretrain_losses", ("loss", "metric", "imitation"),
                        ("total", "L_metric", "L_imitation"))


def write_report(report: dict[str, Any], out_dir: str | os.PathLike) -> Path:
    """``pretrain_report.json``: the pretraining's held-out losses and the built bank's figures."""
    return write_json(Path(out_dir) / "pretrain_report.json", {"format": "era-pretrain-report", "version": 1, **report})
