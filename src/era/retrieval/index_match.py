"""What a retrieval index is judged by: whether the decisions it makes are exact search's.

:func:`decision_match` gives ``match(index)``: the share of a probe's decisions whose fused command
(the retrieval's own, before any verification) is within :data:`MATCH_TOLERANCE` of the one exact
search gives, on :data:`PROBE_SCENES` real, non-empty event lists that no data set, refinement or
benchmark episode holds (curriculum worlds of both blocks under :data:`PROBE_SEED`, flown at a fixed
command: :func:`era.world.probe.engaged_observations`). ``auto`` takes the cheapest index whose match
rate is at least :data:`era.retrieval.index.MATCH_FLOOR` (:func:`era.retrieval.index.choose_index`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable

import numpy as np

from era.retrieval.index import ExactIndex
from era.world.events import Observation
from era.world.probe import engaged_observations

#: Two fused commands match when every component is within this (m/s).
MATCH_TOLERANCE = 1e-3
#: Probe decisions, half in each block's curriculum profile, and the seed their worlds reset with.
PROBE_SCENES, PROBE_SEED = 256, 7_700_001


def probe_scenes(n: int = PROBE_SCENES, seed: int = PROBE_SEED) -> Observation:
    """``n`` engaged event lists, the first half from the medium curriculum profile, the rest extreme."""
    parts = [engaged_observations(m, seed, block) for m, block in ((n // 2, "medium"), (n - n // 2, "extreme"))]
    K = max(p.events.shape[1] for p in parts)
    pad = lambda a, fill: np.concatenate([a, np.full((a.shape[0], K - a.shape[1], *a.shape[2:]), fill, a.dtype)], 1)  # noqa: E731
    return Observation(np.concatenate([pad(p.events, 0.0) for p in parts]),
                       np.concatenate([pad(p.mask, False) for p in parts]),
                       np.concatenate([p.ego_velocity for p in parts]), np.concatenate([p.goal_delta for p in parts]))


def decision_match(ckpt: Any, teacher: Callable[[Observation], np.ndarray], scenes: Observation | None = None
                   ) -> Callable[[Any], float]:
    """``match(index)`` for the checkpoint ``ckpt`` (its bank, encoder, dynamics and ERA settings,
    verification off; ``teacher``: the coverage fallback's policy): the share of ``scenes`` (default
    :func:`probe_scenes`, made on first use) whose fused command under ``index`` matches exact
    search's. The exact commands are computed once."""
    from era.retrieval.decide import decide  # decide imports the bank, which holds this probe

    state: dict[str, Any] = {}

    def commands(index: Any) -> np.ndarray:
        with ckpt.bank.using(index):
            return decide(ckpt, replace(ckpt.era, verify=False), state["scenes"], teacher=teacher).command

    def match(index: Any) -> float:
        if "exact" not in state:
            state["scenes"] = probe_scenes() if scenes is None else scenes
            state["exact"] = commands(ExactIndex(ckpt.bank.dim, ckpt.bank.index_config))
        got = commands(index)
        return float(np.mean(np.abs(got - state["exact"]).max(axis=1) <= MATCH_TOLERANCE))

    return match
