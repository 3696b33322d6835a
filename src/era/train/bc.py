"""Behavioural cloning (BC-IL): an MLP on the nearest-N fixed-width observation, trained on the
same expert pairs as ERA to predict the same residual action ``a* = v_teacher − v_nominal``.

Every pair is used, also those with an empty event list (whose target is zero), so that BC
learns to do nothing when nothing is near, like the teacher. Episodes are split 90/10 for a
held-out loss; training is seeded and runs on a fixed thread count.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from era.controllers.mlp import MLPPolicy, save_policy
from era.errors import InputError
from era.train.config import BCConfig
from era.train.curves import write_curves
from era.train.dataset import ExpertDataset, subset_episodes
from era.world.events import fixed_width


def train_bc(dataset: ExpertDataset, cfg: BCConfig | None = None, progress: bool = True
             ) -> tuple[MLPPolicy, list[dict[str, float]]]:
    """Train BC; returns the policy and its per-epoch train / held-out losses."""
    import torch
    from torch import nn
    from tqdm import tqdm

    cfg = cfg or BCConfig()
    if len(dataset) == 0:
        raise InputError("data set: it holds no pairs")
    ds = subset_episodes(dataset, cfg.fraction, cfg.seed) if cfg.fraction < 1.0 else dataset
    episodes = np.unique(ds.episode)
    if len(episodes) < 2:
        raise InputError(f"data set: at least 2 episodes are needed for a held-out split, got {len(episodes)}")
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    held_eps = rng.permutation(episodes)[: max(1, int(round(cfg.holdout * len(episodes))))]
    held = np.isin(ds.episode, held_eps)
    x = np.concatenate([fixed_width(ds.observations(np.arange(s, min(s + 4096, len(ds)))), cfg.nearest, cfg.goal_range)
                        for s in range(0, len(ds), 4096)])
    y = ds.action.astype(np.float32)
    mean = x[~held].mean(axis=0)
    std = np.maximum(x[~held].std(axis=0), 1e-3)
    xt = torch.as_tensor((x - mean) / std, dtype=torch.float32)
    yt = torch.as_tensor(y)
    layers: list[nn.Module] = []
    width = x.shape[1]
    for h in cfg.hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, 3))
    net = nn.Sequential(*layers)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    train_idx = torch.as_tensor(np.nonzero(~held)[0])
    held_idx = torch.as_tensor(np.nonzero(held)[0])
    gen = torch.Generator().manual_seed(cfg.seed)
    history = []
    bar = tqdm(range(cfg.epochs), desc="train-bc", unit="epoch", disable=not progress, dynamic_ncols=True)
    for epoch in bar:
        perm = train_idx[torch.randperm(len(train_idx), generator=gen)]
        total, nb = 0.0, 0
        for s in range(0, len(perm), cfg.batch_size):
            idx = perm[s : s + cfg.batch_size]
            loss = ((net(xt[idx]) - yt[idx]) ** 2).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total, nb = total + loss.item(), nb + 1
        with torch.no_grad():
            h_loss = ((net(xt[held_idx]) - yt[held_idx]) ** 2).sum(-1).mean().item()
        history.append({"epoch": epoch + 1, "train_loss": total / nb, "heldout_loss": h_loss})
        bar.set_postfix(train=f"{total / nb:.4f}", heldout=f"{h_loss:.4f}")
    bar.close()
    linears = [m for m in net if isinstance(m, nn.Linear)]
    policy = MLPPolicy(
        kind="bc", nearest=cfg.nearest, goal_range=cfg.goal_range, activation="relu", obs_mean=mean.astype(np.float32),
        obs_std=std.astype(np.float32), obs_clip=np.inf,
        weights=tuple(m.weight.detach().numpy().T.copy() for m in linears),
        biases=tuple(m.bias.detach().numpy().copy() for m in linears), out_clip=np.inf, out_scale=1.0,
        meta={"fraction": cfg.fraction, "pairs": int((~held).sum()), "heldout_pairs": int(held.sum()),
              "episodes": int(len(episodes)), "seed": cfg.seed, "final": history[-1]},
    )
    return policy, history


def save_bc(policy: MLPPolicy, history: list[dict[str, Any]], out: str | os.PathLike) -> Path:
    """The model directory plus ``losses.csv`` / ``losses.png``."""
    path = save_policy(policy, out)
    write_curves(history, path, "losses", ("loss",))
    return path
