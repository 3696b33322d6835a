"""The ERA controller: :func:`era.retrieval.decide.decide` behind the Controller contract, with
counters of what its decisions did (:meth:`ERAController.stats`) and a trace on request.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable

import numba
import numpy as np

from era.codes import GROUND
from era.controllers.base import Controller
from era.controllers.vpf import VPFController
from era.forecast.config import WorldModelConfig
from era.forecast.world_model import WorldModel, believe
from era.retrieval.checkpoint import Checkpoint
from era.retrieval.confidence import ACTION_BRAKE
from era.retrieval.config import PAPER_ERA, ERAConfig
from era.retrieval.decide import Decision, compile_kernels, decide, traces
from era.world.config import EventConfig, VPFConfig, WorldConfig
from era.world.events import Observation
from era.world.probe import warm_up_observation


def coverage_teacher(cfg: ERAConfig) -> Callable[[Observation], np.ndarray]:
    """The policy ERA's coverage fallback flies: the VPF teacher of ``cfg.coverage_fallback``, never faster
    than ERA's own ``v_max`` (handed to :func:`era.retrieval.decide.decide`, which gives it rows of an
    observation already validated, so the teacher's own ``act`` would check them again)."""
    teacher: VPFConfig = cfg.coverage_fallback.teacher
    if teacher.v_max > cfg.v_max:
        teacher = replace(teacher, v_max=cfg.v_max)
    return VPFController(teacher)._act


class ERAController(Controller):
    """ERA behind the Controller contract.

    Args:
        checkpoint: the deployed model.
        cws, stability_filter, confidence_fallback, verify, search, search_trigger, search_candidates: override
            the checkpoint's settings (ablations; ``search``: the verification's wide search, ``search_trigger``
            when it runs, ``search_candidates`` which it scores).
        paper: fly the paper's decision (:data:`~era.retrieval.config.PAPER_ERA`: no reliability gate,
            coverage fallback or check) on the checkpoint's bank, before the overrides.
        name: the method name rows carry.
        world, events: what the verification's forecast knows of the world (radii, limits, planes,
            sensing radius; the defaults when None).
        world_model: the verification forecasts a world model's belief (:mod:`era.forecast.world_model`:
            tracks, their motion models and uncertainty) instead of the raw list; retrieval still reads
            the raw list, as its bank was built on raw lists.
        compiled: encoder to confidence in one compiled pass (:mod:`era.retrieval.compiled`, bit for bit the
            same decision) where the bank's index has one (the default); false: through the NumPy stages, its definition.
    """

    def __init__(self, checkpoint: Checkpoint, cws: bool | None = None, stability_filter: bool | None = None,
                 name: str = "era", confidence_fallback: bool | None = None, verify: bool | None = None,
                 search: bool | None = None, world: WorldConfig | None = None, events: EventConfig | None = None,
                 paper: bool = False, world_model: WorldModelConfig | None = None, search_trigger: str | None = None,
                 search_candidates: str | None = None, compiled: bool = True):
        self.checkpoint = checkpoint
        self.compiled = compiled
        self.world_model = None if world_model is None else WorldModel(world_model, (world or WorldConfig()).dt)
        self.world, self.events = world, events
        cfg = replace(checkpoint.era, **PAPER_ERA) if paper else checkpoint.era
        if verify is not None:
            cfg = replace(cfg, verify=verify)
        if search is not None:
            cfg = replace(cfg, verification=replace(cfg.verification, search=search))
        if search_trigger is not None:
            cfg = replace(cfg, verification=replace(cfg.verification, search_trigger=search_trigger))
        if search_candidates is not None:
            cfg = replace(cfg, verification=replace(cfg.verification, search_candidates=search_candidates))
        if cws is not None:
            cfg = replace(cfg, cws=cws)
        if stability_filter is not None:
            cfg = replace(cfg, stability_filter=stability_filter)
        if confidence_fallback is not None:
            cfg = replace(cfg, confidence_fallback=confidence_fallback)
        self.config = cfg
        self._teacher = coverage_teacher(cfg)
        self.name = name
        self.v_max = cfg.v_max
        self._counts = dict.fromkeys(_COUNTERS, 0)
        self.last_decision: Decision | None = None
        self.last_belief = None  # the world model's belief of the last decision (None: the raw list)
        warm = compile_kernels(checkpoint, cfg, world, events, self._teacher)  # now, not in the first decision in flight
        tally_decision(warm, warm_up_observation(), cfg.stability_filter)

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        super().reset(seed, batch_size)
        if self.world_model is not None:
            self.world_model.reset(batch_size)
        self._counts = dict.fromkeys(self._counts, 0)

    def _decide(self, obs: Observation) -> Decision:
        self.last_belief, forecast, motion = believe(self.world_model, obs)  # retrieval reads obs, the check forecast
        dec = decide(self.checkpoint, self.config, obs, self.world, self.events, self._teacher, forecast, motion,
                     self.compiled)
        self.last_decision = dec
        c = self._counts
        c["decisions"] += obs.batch_size
        if not len(dec.rows):
            return dec
        tally, engaged = tally_decision(dec, obs, self.config.stability_filter)
        for name, value in zip(_TALLIED, tally):
            c[name] += int(value)
        if dec.confidence is not None:
            c["confidence_decisions"] += int(tally[_ENGAGED])
            c["confidence_sum"] += float(dec.confidence[engaged].sum())
        return dec

    def _act(self, obs: Observation) -> np.ndarray:
        return self._decide(obs).command

    def _act_with_trace(self, obs: Observation) -> tuple[np.ndarray, list[dict[str, Any]]]:
        dec = self._decide(obs)
        out = traces(self.checkpoint, dec, len(dec.command), self.name)
        if self.last_belief is not None:
            for b, t in enumerate(out):
                t["world_model"] = self.last_belief.describe(b, self.world_model.dt)
        return dec.command, out

    def row_fields(self) -> dict[str, Any]:
        """The bank's entries and the checkpoint's refinement episodes (0: the expert bank, ERA-0)."""
        return {"bank_size": len(self.checkpoint.bank),
                "refinement_episodes": self.checkpoint.meta.get("refinement_episodes")}

    def stats(self) -> dict[str, int]:
        """Counts since reset: decisions, retrievals, candidates, filter rejections, forced nearest
        entries (the filter rejected every candidate), gated candidates, coverage fallbacks (and brakes
        among them), engaged decisions (an intruder in the list) and the coverage fallbacks among them,
        the summed confidence of engaged decisions, and of the verified engaged decisions: how many,
        their unsafe proposals, overrides, wide searches and candidates scored."""
        return dict(self._counts)


def tally_decision(dec: Decision, obs: Observation, filtered: bool) -> tuple[np.ndarray, np.ndarray]:
    """What :meth:`ERAController.stats` counts of one decision with engaged rows: the counts of :data:`_TALLIED`
    and the engaged rows ([n] bool), in one compiled pass (``filtered``: the stability filter was on)."""
    ver, cover, n = dec.verification, dec.coverage_fallback_action, len(dec.rows)
    flags = np.zeros(n, bool)
    return _tally(np.ascontiguousarray(obs.mask), np.ascontiguousarray(obs.events), dec.rows, dec.accepted,
                  dec.forced_nearest, _NO_GATE if dec.gated is None else dec.gated, dec.gated is not None,
                  np.zeros(n, np.int8) if cover is None else cover, ACTION_BRAKE,
                  flags if ver is None else ver.unsafe_proposal, flags if ver is None else ver.overridden,
                  flags if ver is None else ver.searched, _NO_SCORES if ver is None else ver.scored, ver is not None,
                  bool(filtered))


#: The counters :func:`_tally` counts, in its order.
_TALLIED = ("retrievals", "candidates", "gated", "rejected", "forced_nearest", "engaged_decisions",
            "coverage_fallbacks", "brakes", "engaged_coverage_fallbacks", "verified_decisions", "unsafe_proposals",
            "overrides", "searches", "candidates_scored")
_ENGAGED = _TALLIED.index("engaged_decisions")
_NO_GATE = np.zeros((1, 1), bool)
_NO_SCORES = np.zeros(1, np.int64)


@numba.njit(cache=True, nogil=True)
def _tally(mask, events, rows, accepted, forced, gated, has_gate, cover, brake, unsafe, overridden, searched, scored,
           verified, filtered):  # pragma: no cover - compiled
    """One decision's counts, in :data:`_TALLIED`'s order, and which of its rows were engaged (an intruder in
    the list, as the benchmark counts engaged steps); integer counts only, so no bit depends on their order."""
    n, k = accepted.shape
    out = np.zeros(len(_TALLIED), np.int64)
    engaged = np.zeros(n, np.bool_)
    out[0], out[1] = n, n * k
    for j in range(n):
        b = rows[j]
        for e in range(mask.shape[1]):
            engaged[j] = engaged[j] or (mask[b, e] and events[b, e, 0] < GROUND)
        for i in range(k):
            out[2] += has_gate and gated[j, i]
            out[3] -= accepted[j, i]
        out[4] += forced[j]
        out[5] += engaged[j]
        out[6] += cover[j] != 0
        out[7] += cover[j] == brake
        out[8] += cover[j] != 0 and engaged[j]
        if verified and engaged[j]:
            out[9] += 1
            out[10] += unsafe[j]
            out[11] += overridden[j]
            out[12] += searched[j]
            out[13] += scored[j]
    # rejected by the filter: candidates neither accepted nor gated, the forced nearest counted back
    out[3] = out[1] + out[3] - out[2] + out[4] if filtered else 0
    return out, engaged


#: ERAController's counters (see :meth:`ERAController.stats`).
_COUNTERS = ("decisions", "retrievals", "candidates", "rejected", "forced_nearest", "gated", "coverage_fallbacks",
             "brakes", "engaged_decisions", "engaged_coverage_fallbacks", "confidence_decisions", "confidence_sum",
             "verified_decisions", "unsafe_proposals", "overrides", "searches", "candidates_scored")
