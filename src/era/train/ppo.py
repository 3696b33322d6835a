"""PPO (stable-baselines3) on the project's Gymnasium environment.

The agent sees the fixed-width nearest-8 observation (goal offsets shortened to 10 m, as BC),
outputs a normalised residual in [-1, 1]³ (times v_max, on the nominal velocity, none when
nothing is in range), is rewarded by :mod:`era.world.rewards`' shaping, and trains under the curriculum:
every rollout, each environment's profile and difficulty follow the refinement schedule over
the training budget (ramp over the first half), nudged by recent success. Observations are
normalised by ``VecNormalize``; periodic evaluation on the medium profile, policy snapshots
and a learning curve are written. The deployable export is an :class:`~era.controllers.mlp.MLPPolicy`
(the deterministic actor with the observation statistics), so acting never needs SB3.

The run resumes: at the first rollout boundary at or after every ``checkpoint_every`` steps (and at the
end) it writes a policy snapshot and its resume state (:mod:`era.train.ppo_state`: SB3's zip, read back
without unpickling, and the rest as arrays), then restarts the training environments from seeds of
(seed, step). A killed run re-run on the same folder goes on from its last state and ends bit for bit
where the uninterrupted run ends.
"""

from __future__ import annotations

import csv
import io
import os
import shutil
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from era.artifacts.io import write_text
from era.artifacts.plots import pyplot, save_figure
from era.codes import SAFE
from era.controllers.mlp import MLPPolicy, save_policy
from era.eval.metrics import engaged_rate
from era.seeding import derive_seed
from era.train import ppo_state
from era.train.config import PPOConfig
from era.train.curriculum import difficulty, profile_for
from era.train.ppo_state import RECENT_EPISODES, RESUME_DIR, ResumeState
from era.train.refine.config import RefineConfig
from era.world.config import V_MAX
from era.world.env import UAVAvoidEnv

#: Where the policy snapshots go inside the output folder (``ppo_STEPS``).
CHECKPOINTS = "checkpoints"


def _env_factory(cfg: PPOConfig, spawner: str, difficulty: float | None, seed: int):
    def make():
        from stable_baselines3.common.monitor import Monitor

        env = UAVAvoidEnv(spawner=spawner, difficulty=difficulty, observation="nearest", nearest=cfg.nearest,
                          goal_range=cfg.goal_range, action="residual", max_steps=cfg.max_steps)
        env.reset(seed=seed)
        return Monitor(env)

    return make


@dataclass(frozen=True)
class _Run:
    """One training run's fixed parts: config, output folder, environments, curriculum schedule."""

    cfg: PPOConfig
    out: Path
    venv: Any
    eval_env: Any
    sched: RefineConfig
    progress: bool


def _make_run(cfg: PPOConfig, out: Path, progress: bool) -> _Run:
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([_env_factory(cfg, "easy", 0.05, cfg.seed + i) for i in range(cfg.n_envs)]),
                        norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=cfg.gamma)
    venv.seed(cfg.seed)
    eval_env = VecNormalize(DummyVecEnv([_env_factory(cfg, "medium", None, cfg.seed + 10_000)]),
                            norm_obs=True, norm_reward=False, clip_obs=10.0, training=False)
    sched = RefineConfig(ramp_steps=max(1, cfg.timesteps // 2))  # refinement's schedule over this budget
    return _Run(cfg, out, venv, eval_env, sched, progress)


def _new_model(cfg: PPOConfig, venv):
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", venv, learning_rate=cfg.lr, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
               n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, ent_coef=cfg.ent_coef,
               policy_kwargs={"net_arch": list(cfg.hidden)}, seed=cfg.seed, device="cpu", verbose=0)


def clear_run(out: Path) -> None:
    """Delete a run's own resume state and policy snapshots (a fresh start must not mix with them)."""
    for name in (RESUME_DIR, CHECKPOINTS):
        shutil.rmtree(out / name, ignore_errors=True)


def train_ppo(cfg: PPOConfig, out: str | os.PathLike, progress: bool = True, return_model: bool = False,
              fresh: bool = False) -> Any:
    """Train PPO into ``OUT/`` (the policy export, snapshots in the same format, curves, the resume state),
    going on from a resume state of this config in ``OUT`` (a finished one is exported again, not retrained).

    ``fresh`` discards a resume state and starts from zero. Returns the run's summary, or
    ``(summary, sb3_model, vec_normalize)`` with ``return_model`` (to compare the export against SB3 in memory).
    """
    import torch

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    state = None if fresh else ppo_state.read_state(out, cfg)
    if state is None:
        clear_run(out)  # snapshots of a run killed before its first resume state (or --force)
    run = _make_run(cfg, out, progress)
    model = _new_model(cfg, run.venv) if state is None else ppo_state.load_model(out, state, run.venv, cfg)
    callback = _curriculum(run, state)
    if state is not None:
        ppo_state.restore_normalisation(state, run.venv)
    if state is None or not state.finished:
        model.learn(total_timesteps=cfg.timesteps - model.num_timesteps, callback=callback,
                    reset_num_timesteps=state is None)
        callback.finish()
    save_policy(export_policy(model, run.venv, cfg), out)
    write_learning_curve(callback.curve, out)
    summary = {"timesteps": cfg.timesteps, "timesteps_reached": int(model.num_timesteps),
               "resumed_from": None if state is None else state.num_timesteps, "curve": callback.curve}
    return (summary, model, run.venv) if return_model else summary


def _curriculum(run: _Run, state: ResumeState | None):
    """The callback that runs the curriculum, evaluates, checkpoints and restarts the environments."""
    from stable_baselines3.common.callbacks import BaseCallback

    cfg = run.cfg

    class Curriculum(BaseCallback):
        """Sets profile and difficulty every rollout; evaluates and checkpoints periodically."""

        def __init__(self):
            super().__init__()
            self.recent: deque[float] = deque(maxlen=RECENT_EPISODES)
            self.ep_steps = np.zeros(cfg.n_envs)
            self.ep_safe = np.zeros(cfg.n_envs)
            self.next_eval, self.next_ckpt = cfg.eval_every, cfg.checkpoint_every
            self.curve: list[dict[str, Any]] = []
            self.pending = state  # restored at the resumed run's first rollout boundary
            self.difficulty = 0.0
            self.bar = None
            if state is not None:
                self._restore(state)

        def _restore(self, s: ResumeState) -> None:
            self.recent.extend(float(x) for x in s.arrays["recent"])
            self.ep_steps, self.ep_safe = s.arrays["ep_steps"].copy(), s.arrays["ep_safe"].copy()
            self.next_eval, self.next_ckpt, self.curve = s.next_eval, s.next_ckpt, list(s.curve)

        def snapshot(self, finished: bool = False) -> ResumeState:
            """This moment as a resume state (RNGs, statistics, counters, the curve so far)."""
            rng_arrays, rng = ppo_state.capture_rngs(run.eval_env)
            arrays = {**ppo_state.normalisation_arrays(run.venv), **ppo_state.info_arrays(self.model), **rng_arrays,
                      "recent": np.asarray(self.recent, dtype=np.float64), "ep_steps": self.ep_steps.copy(),
                      "ep_safe": self.ep_safe.copy()}
            return ResumeState(int(self.model.num_timesteps), finished, self.next_eval, self.next_ckpt,
                               tuple(self.curve), arrays, rng)

        def _on_training_start(self) -> None:
            from tqdm import tqdm

            self.bar = tqdm(total=cfg.timesteps, initial=self.num_timesteps, desc="train-ppo", unit="step",
                            disable=not run.progress, dynamic_ncols=True, unit_scale=True)

        def _on_rollout_start(self) -> None:
            resumed = self.pending is not None
            if resumed:  # back to the moment the state was written, then on as the uninterrupted run went
                ppo_state.restore_rngs(self.pending, run.eval_env)
                self.pending = None
            d = difficulty(run.sched, self.num_timesteps, float(np.mean(self.recent)) if self.recent else 0.0)
            self.training_env.env_method("set_curriculum", profile_for(run.sched, d), d)
            self.difficulty = d
            due = self.num_timesteps >= self.next_ckpt
            if due:
                while self.next_ckpt <= self.num_timesteps:
                    self.next_ckpt += cfg.checkpoint_every
                self._checkpoint()
            if due or resumed:
                self._restart()

        def _checkpoint(self, finished: bool = False) -> None:
            """A policy snapshot in ERA's format, then the resume state (the snapshot first: a state never
            outruns its snapshot)."""
            save_policy(export_policy(self.model, run.venv, cfg), run.out / CHECKPOINTS / f"ppo_{self.num_timesteps}")
            ppo_state.write_state(run.out, cfg, self.snapshot(finished), self.model)

        def finish(self) -> None:
            """At the end: the last snapshot if one is due, and the finished resume state."""
            if self.num_timesteps >= self.next_ckpt:
                self.next_ckpt += cfg.checkpoint_every
                self._checkpoint(finished=True)
            else:
                ppo_state.write_state(run.out, cfg, self.snapshot(finished=True), self.model)

        def _restart(self) -> None:
            """Reset every training environment from seeds of (seed, step) and hand SB3 the new observations, so
            the rollouts after a checkpoint depend only on what the state holds (cut episodes bootstrap as at a time limit)."""
            run.venv.seed(derive_seed(cfg.seed, "ppo/restart", self.num_timesteps))
            self.model._last_obs = run.venv.reset()
            self.model._last_episode_starts = np.ones(cfg.n_envs, dtype=bool)
            self.ep_steps[:] = self.ep_safe[:] = 0

        def _on_step(self) -> bool:
            for i, info in enumerate(self.locals["infos"]):
                if info.get("engaged"):
                    self.ep_steps[i] += 1
                    self.ep_safe[i] += info["outcome"] == SAFE
                if self.locals["dones"][i]:
                    rate = engaged_rate(self.ep_safe[i], self.ep_steps[i])
                    self.recent.append(1.0 if rate is None else rate)  # nothing engaged: a success
                    self.ep_steps[i] = self.ep_safe[i] = 0
            self.bar.update(cfg.n_envs)
            if self.num_timesteps >= self.next_eval:
                self.next_eval += cfg.eval_every
                self.curve.append(self._evaluate())
            return True

        def _evaluate(self) -> dict[str, Any]:
            run.eval_env.obs_rms = run.venv.obs_rms
            rewards, safe, engaged, reached = [], 0, 0, 0
            for _ in range(cfg.eval_episodes):
                obs = run.eval_env.reset()
                done, total = False, 0.0
                while not done:
                    action, _ = self.model.predict(obs, deterministic=True)
                    obs, r, dones, infos = run.eval_env.step(action)
                    total += float(r[0])
                    done = bool(dones[0])
                    info = infos[0]
                    if info.get("engaged"):
                        engaged += 1
                        safe += info["outcome"] == SAFE
                reached += info["goal_distance"] < 2.0
                rewards.append(total)
            ep_rewards = [e["r"] for e in self.model.ep_info_buffer]
            return {"timesteps": self.num_timesteps, "train_episode_reward": float(np.mean(ep_rewards)) if ep_rewards else None,
                    "eval_reward": float(np.mean(rewards)), "eval_success_rate": engaged_rate(safe, engaged),
                    "eval_goal_reach_rate": reached / cfg.eval_episodes,
                    "difficulty": self.difficulty}

        def _on_training_end(self) -> None:
            self.bar.close()

    return Curriculum()


def export_policy(model, venv, cfg: PPOConfig) -> MLPPolicy:
    """The deterministic actor (mean action) with VecNormalize's observation statistics."""
    from torch import nn

    pol = model.policy
    linears = [m for m in pol.mlp_extractor.policy_net if isinstance(m, nn.Linear)] + [pol.action_net]
    rms = venv.obs_rms
    return MLPPolicy(
        kind="ppo", nearest=cfg.nearest, goal_range=cfg.goal_range, activation="tanh",
        obs_mean=rms.mean.astype(np.float32), obs_std=np.sqrt(rms.var + venv.epsilon).astype(np.float32),
        obs_clip=float(venv.clip_obs), weights=tuple(m.weight.detach().numpy().T.copy() for m in linears),
        biases=tuple(m.bias.detach().numpy().copy() for m in linears), out_clip=1.0,
        out_scale=V_MAX,  # the env's residual action scale: its (default) world's v_max
        meta={"timesteps": cfg.timesteps, "seed": cfg.seed, "n_envs": cfg.n_envs},
    )


def write_learning_curve(curve: list[dict[str, Any]], out: Path) -> None:
    """``learning_curve.csv`` and ``learning_curve.png``."""
    plt = pyplot()

    cols = ["timesteps", "train_episode_reward", "eval_reward", "eval_success_rate", "eval_goal_reach_rate", "difficulty"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    w.writerows(curve)
    write_text(out / "learning_curve.csv", buf.getvalue())
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 3.6))
    t = [c["timesteps"] for c in curve]
    nan = lambda k: [np.nan if c[k] is None else c[k] for c in curve]  # noqa: E731
    a1.plot(t, nan("train_episode_reward"), label="training episodes (curriculum)")
    a1.plot(t, nan("eval_reward"), label="evaluation (medium)")
    a1.set_xlabel("timesteps (environment steps)")
    a1.set_ylabel("episode reward (reward units)")
    a1.set_title("episode reward")
    a1.legend(fontsize=8)
    a2.plot(t, nan("eval_success_rate"), label="eval success rate")
    a2.plot(t, nan("eval_goal_reach_rate"), label="eval goal reach")
    a2.plot(t, nan("difficulty"), ls="--", color="gray", label="curriculum difficulty")
    a2.set_ylim(0, 1)
    a2.set_xlabel("timesteps (environment steps)")
    a2.set_ylabel("rate; difficulty (0–1)")
    a2.set_title("evaluation rates and the curriculum")
    a2.legend(fontsize=8)
    fig.suptitle("PPO learning curve", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / "learning_curve.png", dpi=110)
