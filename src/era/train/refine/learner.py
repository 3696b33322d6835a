"""The per-step online updates of one refinement episode (the paper's Algorithm 1, line 10):
reliability down-weighting, bank growth from settled decisions (ERA's own safe actions, or the
levers' relabels) and stalls, with the records the episode's summary and log are made from."""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np

from era.codes import COLLISION, SAFE, WARNING, is_engaged
from era.controllers.base import Controller
from era.controllers.era import ERAController
from era.controllers.oracle import OracleController
from era.controllers.vpf import VPFController
from era.retrieval.bank import (
    SOURCE_ONLINE_ORACLE,
    SOURCE_ONLINE_SELF,
    SOURCE_ONLINE_TEACHER,
    SOURCE_SEARCHED,
    SOURCE_VERIFIED,
)
from era.retrieval.checkpoint import Checkpoint
from era.retrieval.decide import proposal_entries, used_entries
from era.retrieval.encoder import encode
from era.train.refine.config import RefineConfig
from era.world.actions import nominal_velocity, speed_clip
from era.world.rewards import step_reward
from era.world.successor import kinematic_successor

#: Per-episode lever counters (the log's episode extras; none in the paper's mode).
LEVER_COUNTERS = ("grown_self", "grown_teacher", "grown_oracle", "relabelled", "skipped_slow", "skipped_no_progress",
                  "stalled", "grown_verified", "grown_searched", "verified", "unsafe_proposals", "overrides", "searches")
_GROWN = {SOURCE_ONLINE_SELF: "grown_self", SOURCE_ONLINE_TEACHER: "grown_teacher", SOURCE_ONLINE_ORACLE: "grown_oracle",
          SOURCE_VERIFIED: "grown_verified", SOURCE_SEARCHED: "grown_searched"}


#: An episode's verification rates (``training.csv``) and the counters they divide by ``verified``.
VERIFICATION_RATES = {"unsafe_proposal_rate": "unsafe_proposals", "override_rate": "overrides", "search_rate": "searches"}


def verification_rates(counts: dict[str, int]) -> dict[str, float | None]:
    """An episode's share of verified decisions whose proposal was predicted to make contact, was
    overridden, or went to the wide search (None: no decision was verified)."""
    n = counts["verified"]
    return {rate: counts[c] / n if n else None for rate, c in VERIFICATION_RATES.items()}


class TruthTap(Controller):
    """ERA flying as ever, under a controller the episode runner takes for privileged: the true
    state it hands over before each decision goes into ``ring`` (hindsight labels), never to ERA."""

    privileged = True

    def __init__(self, controller: ERAController, ring: deque):
        self.controller, self.ring = controller, ring
        self.name, self.v_max = controller.name, controller.v_max

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        self.controller.reset(seed, batch_size)
        self.ring.clear()

    def see(self, truth: Any) -> None:
        self.ring.append(truth)

    def _act(self, obs):
        return self.controller._act(obs)

    def stats(self) -> dict[str, int]:
        return self.controller.stats()


class EpisodeLearner:
    """The per-step online updates of one episode (reliability, growth) and its records."""

    def __init__(self, ckpt: Checkpoint, cfg: RefineConfig, controller: ERAController, episode: int, goal_distance: float):
        self.ckpt, self.cfg, self.ctrl, self.episode = ckpt, cfg, controller, episode
        self.prev_goal = self.start_goal = goal_distance
        self.goal_after: list[float] = []  # goal distance after each step (m)
        self.speed: list[float] = []  # executed command speed of each step (m/s)
        self.truths: deque = deque(maxlen=cfg.growth_horizon)  # the true states of the last H decisions
        self.counts = dict.fromkeys(LEVER_COUNTERS, 0)
        self.relabel_s = 0.0
        self._labeller: Any = None
        if cfg.label == "teacher":
            self._labeller = VPFController(cfg.teacher)
        elif cfg.label == "hindsight":
            self._labeller = OracleController(cfg.oracle, v_max=ckpt.era.v_max)
        dim = ckpt.encoder.latent_dim
        self.obs: list = []
        self.z: list[np.ndarray] = []
        self.a: list[np.ndarray] = []
        self.engaged_dec: list[bool] = []
        self.used: list[np.ndarray] = []
        self.outcome: list[int] = []
        self.reward: list[float] = []
        self.engaged: list[bool] = []
        self.zero = np.zeros(dim, np.float32)
        self.appended = self.merged = self.replaced = self.downweighted = 0

    def __call__(self, t: int, obs, cmd, out) -> None:
        cfg, bank = self.cfg, self.ckpt.bank
        dec = self.ctrl.last_decision
        on = len(dec.rows) == 1
        self.obs.append(obs)
        self.z.append(dec.z[0] if on else self.zero)
        self.a.append(dec.residual[0].astype(np.float32))
        self.engaged_dec.append(on)
        self.used.append(used_entries(dec, 0) if on else np.zeros(0, np.int64))
        if on and dec.verification is not None:
            self._correct(t, dec)
        o = int(out.outcome[0])
        self.outcome.append(o)
        engaged = bool(is_engaged(obs.intruder_mask.any(), o))  # as the benchmark counts (the ground alone: no)
        self.engaged.append(engaged)
        gd = float(out.goal_distance[0])
        r = step_reward(out.outcome, out.min_surface_distance, np.array([self.prev_goal - gd]), np.array([engaged]),
                        out.newly_reached, cfg.reward)
        self.prev_goal = gd
        self.goal_after.append(gd)
        self.speed.append(float(np.sqrt(np.dot(cmd[0], cmd[0]))))
        self.reward.append(float(r[0]))
        # reliability: the entries that shaped this (and optionally the previous) decisions
        if o in (WARNING, COLLISION):
            factor = cfg.warning_factor if o == WARNING else cfg.collision_factor
            blamed = np.concatenate(self.used[max(0, t - cfg.blame_steps): t + 1])
            if blamed.size:
                bank.downweight(blamed, factor, cfg.rho_min)
                self.downweighted += int(blamed.size)
        # stall: a safe engaged step that ends stall_steps steps of (almost) no goal progress
        n = cfg.stall_steps
        if n and o == SAFE and on and t + 1 >= n:
            before = self.goal_after[t - n] if t >= n else self.start_goal
            if before - gd < cfg.stall_progress and self.used[t].size:
                bank.downweight(self.used[t], cfg.stall_factor, cfg.rho_min)
                self.counts["stalled"] += 1
        # growth: decision c = t − H + 1 is settled once its H outcomes are in
        c = t - cfg.growth_horizon + 1
        if c >= 0 and self.engaged_dec[c]:
            self._settle(c, t)

    def _correct(self, t: int, dec) -> None:
        """Learning from the verification's correction of decision ``t`` (its counters always; the entry and
        the proposal's reliability with ``RefineConfig.corrections``)."""
        ver, cfg, counts = dec.verification, self.cfg, self.counts
        counts["verified"] += 1
        counts["unsafe_proposals"] += int(ver.unsafe_proposal[0])
        counts["searches"] += int(ver.searched[0])
        if not ver.overridden[0]:
            return
        counts["overrides"] += 1
        if not cfg.corrections:
            return
        proposal = proposal_entries(dec, 0)
        if cfg.override_factor < 1.0 and proposal.size:
            self.ckpt.bank.downweight(proposal, cfg.override_factor, cfg.rho_min)
            self.downweighted += int(proposal.size)
        a = self.a[t]
        self._grow(t, a, self._successor(t, a), SOURCE_SEARCHED if ver.searched[0] else SOURCE_VERIFIED)

    def _settle(self, c: int, t: int) -> None:
        """Grow (or not) the entry of settled decision ``c`` (its window: steps ``c … t``)."""
        cfg = self.cfg
        safe = all(x == SAFE for x in self.outcome[c: t + 1])
        if cfg.label != "self" and (cfg.relabel == "all" or not safe):
            tic = time.perf_counter()
            a, source, speed = self._relabel(c)
            self.counts["relabelled"] += 1
            if cfg.min_growth_speed and speed < cfg.min_growth_speed:
                self.counts["skipped_slow"] += 1
            else:
                self._grow(c, a, self._successor(c, a), source)
            self.relabel_s += time.perf_counter() - tic
            return
        if not safe:
            return
        if cfg.min_growth_speed and self.speed[c] < cfg.min_growth_speed:
            self.counts["skipped_slow"] += 1
            return
        if cfg.min_growth_progress is not None:
            before = self.goal_after[c - 1] if c else self.start_goal
            if before - self.goal_after[t] < cfg.min_growth_progress:
                self.counts["skipped_no_progress"] += 1
                return
        self._grow(c, self.a[c], self.z[c + 1], SOURCE_ONLINE_SELF)

    def _relabel(self, c: int) -> tuple[np.ndarray, int, float]:
        """The label's residual at decision ``c``'s state, its source code and its command's speed."""
        obs = self.obs[c]
        if self.cfg.label == "teacher":
            cmd, source = self._labeller.act(obs), SOURCE_ONLINE_TEACHER
        else:  # the ring holds the true states of decisions c … t, oldest first
            cmd, source = self._labeller.plan(self.truths[0])[0], SOURCE_ONLINE_ORACLE
        era = self.ckpt.era
        nominal = nominal_velocity(obs.goal_delta, era.nominal)
        command = speed_clip(cmd, era.v_max)
        return (command - nominal)[0].astype(np.float32), source, float(np.sqrt(np.dot(command[0], command[0])))

    def _successor(self, c: int, a: np.ndarray) -> np.ndarray:
        """``z_next`` of a relabelled entry: the one-step kinematic successor of ``E_c`` under the
        label's command, encoded (as expert entries get theirs)."""
        obs, era, w = self.obs[c], self.ckpt.era, self.cfg.world
        command = speed_clip(nominal_velocity(obs.goal_delta, era.nominal) + a[None].astype(np.float64), era.v_max)
        nxt = kinematic_successor(obs, command, w.dt, w.a_max, self.cfg.events.sensing_radius)
        return encode(self.ckpt.encoder, nxt)[0] if nxt.mask.any() else self.zero

    def _grow(self, c: int, a: np.ndarray, z_next: np.ndarray, source: int) -> None:
        cfg, bank = self.cfg, self.ckpt.bank
        z = self.z[c]
        d, i = bank.search(z[None], 1)
        if d[0, 0] < cfg.merge_distance2 and np.linalg.norm(bank.action[i[0, 0]] - a) < cfg.merge_action:
            self.merged += 1
            return
        if cfg.capacity is not None and len(bank) >= cfg.capacity:
            # "nearest": the new experience supersedes the entry it makes most redundant
            j = int(i[0, 0]) if cfg.replacement == "nearest" else bank.eviction_candidate(cfg.replacement)
            bank.replace(j, z, a, z_next, source, self.episode, c)
            self.replaced += 1
        else:
            bank.add(z[None], a[None], z_next[None], source, self.episode, c)
            self.appended += 1
        self.counts[_GROWN[source]] += 1
