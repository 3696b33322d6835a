"""Print, as JSON, hashes of what each stage computes on fixed inputs, with this process's dispatch:
``python tests/dispatch_probe.py`` under another CPU's environment (:func:`era.machine.other_dispatch_env`)
shows which stages move with the CPU (tests/test_portability.py)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).parent / "train" / "data" / "refine_paper" / "source"  # a small stored checkpoint


def _hash(arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def probe(steps: int = 120) -> dict[str, str]:
    from era import machine
    from era.controllers.era import coverage_teacher
    from era.controllers.registry import make_controller
    from era.retrieval import checkpoint
    from era.retrieval.config import ERAConfig
    from era.retrieval.decide import decide
    from era.retrieval.encoder import encode_arrays
    from era.world.env import UAVAvoidEnv
    from era.world.events import as_observation

    observations = []
    for spawner, seed in (("medium", 11), ("extreme", 12)):  # VPF's flights: the world's own arithmetic
        env, vpf = UAVAvoidEnv(spawner=spawner), make_controller("vpf")
        raw, _ = env.reset(seed=seed)
        for _ in range(steps):
            obs = as_observation(raw)
            observations.append(obs)
            raw, _, terminated, truncated, _ = env.step(vpf.act(obs)[0])
            if terminated or truncated:
                break
    ckpt = checkpoint.load(SOURCE, backend="exact")
    era_cfg = ERAConfig()
    teacher = coverage_teacher(era_cfg)
    decisions = [decide(ckpt, era_cfg, obs, teacher=teacher, compiled=True) for obs in observations]
    definition = [decide(ckpt, era_cfg, obs, teacher=teacher, compiled=False) for obs in observations]
    latents = np.concatenate([encode_arrays(ckpt.encoder, o.events, o.mask) for o in observations])
    live = latents[np.abs(latents).sum(axis=1) > 0]
    fixed = np.random.default_rng(0).normal(size=live.shape).astype(np.float32)  # latents no encoder made
    planner = make_controller("planner")
    return {
        "fingerprint": machine.fingerprint(),
        "world: VPF's flights": _hash([np.concatenate([o.events[o.mask] for o in observations])]),
        "planner: commands": _hash([planner.act(o)[0] for o in observations]),
        "bank: search of fixed latents, one at a time": _hash([a for z in fixed for a in ckpt.bank.search(z[None], 5)]),
        "bank: search of fixed latents, batched": _hash(ckpt.bank.search(fixed, 5)),
        "encoder: latents": _hash([d.z for d in decisions]),
        "verified ERA: fusion weights": _hash([d.weights for d in decisions]),
        "verified ERA: commands": _hash([d.command for d in decisions]),
        "NumPy definition: encoder latents": _hash([latents]),
        "NumPy definition: fusion weights": _hash([d.weights for d in definition]),
        "NumPy definition: commands": _hash([d.command for d in definition]),
    }


if __name__ == "__main__":
    print(json.dumps(probe()))
