"""The ``mppi`` controller: model predictive path integral control (pytorch-mppi) on the world model's forecast.

The decision-making baseline beside the planner: the same belief (:class:`~era.forecast.world_model.WorldModel`:
tracks, motion models, uncertainty; ``forecast="cv"``: the raw list), the same cost, another optimiser. Each
step it samples ``num_samples`` sequences of velocity commands, one command per physics step over the horizon,
rolls each out through the ego's own model and moves its sequence toward them, each weighed ``exp(-cost / λ)``
(``pytorch_mppi.MPPI_Batched``, the package's batched ``MPPI``).

- State ``[p (3), v (3), t]`` relative to the ego now. MPPI's control is the command's offset from the nominal
  velocity (its zero, the prior its control cost pulls toward, is the goal-directed flight, not a brake); the
  command, clipped to ``v_max``, is tracked as the world tracks it: ``v ← v + clip(u − v, a_max·dt)``,
  ``p ← p + v·dt``, ``t ← t + dt``.
- Cost of a sequence: at every step, the forecast's collision and warning terms (per step and per metre, weighed
  ``discount ** t``) on the clearance to every believed body, each placed at ``t`` by its own motion model
  (:func:`era.forecast.motion.body_positions` at the step times, held in its altitude band) less its uncertainty
  radius ``radius + growth·t``, and to the ground and a ceiling; ``nominal_cost`` per m/s off the nominal
  velocity (averaged over the steps); ``progress_cost`` per metre of goal distance left at the horizon. The
  weights are the planner's (:class:`~era.forecast.config.SearchConfig`): a held command costs what the planner
  scores it (:meth:`MPPIController.evaluate`; the tests compare). It is paid at the last step in one
  vectorised pass over environments × samples × steps × bodies.
- Warm start: the updated sequence is kept and shifted one step at each decision (pytorch-mppi's shift; its new
  last step is the nominal velocity); ``reset`` starts every episode from the nominal velocity held.
- Batched: one ``MPPI_Batched`` for every environment of a batch (its noise shared, its weights each
  environment's own), so a row's commands do not depend on the rows beside it; a batch of another size than
  ``reset``'s (a failsafe's sub-batch) starts the warm start anew.
- Seeded: the noise is drawn from a torch generator seeded at ``reset(seed)``; the same seed gives the same
  commands. torch runs on ``MPPIConfig.threads`` intra-op threads inside ``act`` (set and restored each call).

Parameters (:class:`~era.controllers.config.MPPIConfig`): pytorch-mppi's default temperature ``λ = 1``, the
planner's 1.5 s horizon (30 steps), and 256 samples with a noise of 2 m/s per axis, chosen by a tiny sweep on
training seeds (``BenchConfig(seed=41)``, the first 2 medium and 2 extreme episodes cut at 300 steps; never a
protocol seed): 100 samples (the library's default) collided on 11 steps, 256 on 1 and 512 on 2; σ = 1, 2 and
4 m/s, λ = 0.3, 1 and 3 around them (docs/design.md has the table).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from era.codes import GROUND, STATIC
from era.controllers.base import Controller
from era.controllers.config import MPPIConfig
from era.errors import ConfigError, InputError
from era.forecast.config import WorldModelConfig
from era.forecast.motion import CV, GROWTH, MODEL, PARAMS, RADIUS, body_positions
from era.forecast.scene import world_terms
from era.forecast.world_model import WorldModel, believe
from era.world.actions import nominal_velocity, speed_clip
from era.world.config import EventConfig, WorldConfig
from era.world.events import REL_POS, REL_VEL, TYPE, Observation

#: Where padded body slots sit (m): no clearance to them ever counts.
FAR = 1.0e6
#: The most body distances the cost holds at once (sequences × steps × bodies per chunk of steps).
CHUNK = 1 << 21


class MPPIController(Controller):
    """MPPI on the event list's (or the world model's) forecast (deployable).

    Args:
        config: samples, horizon, temperature, noise, threads and the cost's weights.
        world: the ego's ``dt``, ``v_max``, ``a_max``, the radii, warning distance and planes.
        events: the sensing radius (the ego's altitude when no ground event is listed).
        world_model: decide on a world model's belief (as the planner does) instead of the raw list.
        name: the method name rows carry (``mppi``).
    """

    name = "mppi"

    def __init__(self, config: MPPIConfig | None = None, world: WorldConfig | None = None,
                 events: EventConfig | None = None, world_model: WorldModelConfig | None = None,
                 name: str | None = None):
        import torch  # heavy: only when an MPPI controller is built, never on ``import era``

        self.config = config or MPPIConfig()
        if type(self.config) is not MPPIConfig:
            raise ConfigError("config", self.config, "an MPPIConfig")
        self.world = world or WorldConfig()
        self.events = events or EventConfig()
        self.world_model = None if world_model is None else WorldModel(world_model, self.world.dt)
        self.name = name or "mppi"
        self.v_max = float(self.world.v_max)
        self.steps = max(1, int(round(self.config.horizon / self.world.dt)))
        self.last_belief = None  # the world model's belief of the last decision
        self._torch = torch
        self._generator = torch.Generator()
        self._counts = {"plans": 0, "infeasible": 0}
        self.reset(None, 1)

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        super().reset(seed, batch_size)
        if self.world_model is not None:
            self.world_model.reset(batch_size)
        self._generator.manual_seed(int(self._rng.integers(0, 2 ** 63 - 1)))
        self._build(batch_size)
        self._counts = dict.fromkeys(self._counts, 0)

    def _build(self, n: int) -> None:
        """A fresh ``MPPI_Batched`` for ``n`` environments, its sequence the nominal velocity held."""
        from pytorch_mppi.mppi import MPPI_Batched

        torch, cfg, gen = self._torch, self.config, self._generator

        class Seeded(MPPI_Batched):
            """pytorch-mppi's batched MPPI, its noise drawn from this controller's generator."""

            def _sample_noise(self, shape):
                z = torch.randn(*shape, self.nu, dtype=self.dtype, generator=gen)
                return z * self._noise_sigma_sqrt_diag + self.noise_mu

        lim = torch.full((3,), 2.0 * self.v_max, dtype=torch.float64)  # any command from any nominal velocity
        drawn = gen.get_state()  # the library draws a random first sequence, never flown: the stream stays as it was
        self._mppi = Seeded(self._dynamics, self._running_cost, 7,
                            cfg.noise_sigma ** 2 * torch.eye(3, dtype=torch.float64), n, num_samples=cfg.num_samples,
                            horizon=self.steps, lambda_=cfg.lambda_, u_min=-lim, u_max=lim, step_dependent_dynamics=True)
        gen.set_state(drawn)
        self._mppi.U = torch.zeros((n, self.steps, 3), dtype=torch.float64)
        self.batch_size = n

    # -- the model and the cost, vectorised over environments × sequences × steps × bodies -----------------

    def _dynamics(self, state, u, t):
        """The ego's velocity tracking: [n·S,7] states after physics step ``t`` under control offsets [n·S,3]
        (each step's command and state are kept for the cost)."""
        torch, w, f = self._torch, self.world, self._forecast
        p, v, time = state[:, :3], state[:, 3:6], state[:, 6:]
        u = u + f["nominal_rows"]
        u = u * torch.clamp(self.v_max / torch.linalg.vector_norm(u, dim=1, keepdim=True).clamp_min(1e-12), max=1.0)
        dv = u - v
        dv_max = w.a_max * w.dt
        v = v + dv * torch.clamp(dv_max / torch.linalg.vector_norm(dv, dim=1, keepdim=True).clamp_min(1e-12), max=1.0)
        out = torch.cat([p + v * w.dt, v, time + w.dt], dim=1)
        f["path"][:, t] = out
        f["cmds"][:, t] = u
        return out

    def _running_cost(self, state, u, t):
        """[n·S] zero until the last step, which pays the whole horizon's cost at once (:meth:`_horizon_cost`)."""
        if t < self.steps - 1:
            return self._torch.zeros(state.shape[0], dtype=state.dtype)
        return self._horizon_cost().reshape(-1)

    def _horizon_cost(self):
        """The planner's cost [n,S] of every sequence, from its states and commands at every step (its smallest
        clearance [n,S] is kept in the forecast's ``min_clearance``)."""
        torch, c, w, f = self._torch, self.config.cost, self.world, self._forecast
        n, T = f["goal"].shape[0], self.steps
        x = f["path"].view(n, -1, T, 7)
        p, time = x[..., :3], x[..., 6]  # [n,S,T,3], [n,S,T]
        d = torch.full(time.shape, float("inf"), dtype=x.dtype)
        M = f["q"].shape[2]
        if M:  # in chunks of steps, so that a large batch's [n,S,T,M,3] gaps never sit in memory at once
            chunk = max(1, CHUNK // (p.shape[0] * p.shape[1] * M))
            for a in range(0, T, chunk):
                b = min(T, a + chunk)
                gap = p[:, :, a:b, None, :] - f["q"][:, None, a:b]
                reach = f["reach"][:, None, None, :] + f["growth"][:, None, None, :] * time[:, :, a:b, None]
                d[:, :, a:b] = (torch.linalg.vector_norm(gap, dim=4) - reach).amin(dim=3)
        z = f["z0"][:, None, None] + p[..., 2]
        if w.ground:
            d = torch.minimum(d, z - w.ego_radius)
        if w.ceiling is not None:
            d = torch.minimum(d, w.ceiling - z - w.ego_radius)
        d = d - c.margin
        wd = w.warning_distance
        per = (c.collision_cost * (d < 0.0) + c.collision_depth_cost * torch.relu(-d)
               + c.warning_cost * (d < wd) + c.warning_depth_cost * torch.relu(wd - d))
        off = torch.linalg.vector_norm(f["cmds"].view(n, -1, T, 3) - f["nominal"][:, None, None, :], dim=3).mean(dim=2)
        left = torch.linalg.vector_norm(p[:, :, -1] - f["goal"][:, None, :], dim=2)
        cost = (c.discount ** time * per).sum(dim=2) + c.nominal_cost * off + c.progress_cost * left
        f["min_clearance"], f["cost"] = d.amin(dim=2), cost
        return cost

    def _bodies(self, obs: Observation, motion: np.ndarray | None) -> dict[str, np.ndarray]:
        """Each environment's believed bodies at the step times, placed as the forecast's kernel places them:
        positions [n,T,M,3] relative to the ego now (held in their altitude bands; padding far away), the reach
        ``ego radius + body radius + uncertainty radius now`` [n,M] and its growth [n,M] (m/s), the ego's
        altitude [n] (the ground event's; without one, the sensing radius) and the bodies listed [n]."""
        world, sensing, radius_of, lo, hi = world_terms(self.world, self.events)
        ev, mask = obs.events, obs.mask
        n, T = obs.batch_size, self.steps
        code = ev[..., TYPE]
        ground = mask & (code == GROUND)
        z0 = np.where(ground.any(axis=1), -np.where(ground, ev[..., 3], 0.0).sum(axis=1), sensing)
        live = mask & (code < GROUND)
        count = live.sum(axis=1)
        M = int(count.max(initial=0))
        q, reach, growth = np.full((n, T, M, 3), FAR), np.zeros((n, M)), np.zeros((n, M))
        if M:
            b, j = np.nonzero(live)
            slot = np.concatenate([np.arange(k) for k in count])
            kind = code[b, j].astype(np.intp)
            moving = kind != STATIC
            params = np.zeros((len(b), PARAMS)) if motion is None else motion[b, j]
            params[~moving, MODEL] = CV  # statics stand still: their uncertainty radius stays, it does not grow
            params[~moving, GROWTH] = 0.0
            rel = ev[b, j][:, REL_POS]
            vel = np.where(moving[:, None], ev[b, j][:, REL_VEL] + obs.ego_velocity[b], 0.0)
            times = world.dt * np.arange(1, T + 1)
            path = rel[:, None, :] + times[None, :, None] * vel[:, None, :]  # cv: body_positions' own formula
            other = params[:, MODEL] != CV
            if other.any():
                path[other] = body_positions(rel[other], vel[other], params[other], times, world.dt,
                                             obs.ego_velocity[b[other]])
            path[..., 2] = np.clip(path[..., 2], (lo[kind] - z0[b])[:, None], (hi[kind] - z0[b])[:, None])
            q[b, :, slot] = path
            reach[b, slot] = world.ego_radius + radius_of[kind] + params[:, RADIUS]
            growth[b, slot] = params[:, GROWTH]
        return {"q": q, "reach": reach, "growth": growth, "z0": z0, "considered": count}

    def _prepare(self, obs: Observation, motion: np.ndarray | None, sequences: int) -> tuple[dict, Any]:
        """The forecast the dynamics and cost read for ``sequences`` per environment, and the start states [n,7]."""
        torch = self._torch
        t64 = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64))  # noqa: E731
        n = obs.batch_size
        nominal = speed_clip(nominal_velocity(obs.goal_delta, self.config.cost.nominal), self.v_max)
        bodies = self._bodies(obs, motion)
        f = {key: t64(bodies[key]) for key in ("q", "reach", "growth", "z0")}
        f.update(goal=t64(obs.goal_delta), nominal=t64(nominal), nominal_rows=t64(np.repeat(nominal, sequences, axis=0)),
                 path=torch.empty((n * sequences, self.steps, 7), dtype=torch.float64),
                 cmds=torch.empty((n * sequences, self.steps, 3), dtype=torch.float64),
                 considered=bodies["considered"])
        self._forecast = f
        state = torch.zeros((n, 7), dtype=torch.float64)
        state[:, 3:6] = t64(obs.ego_velocity)
        return f, state

    # -- the decision --------------------------------------------------------------------

    def _decide(self, obs: Observation) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        torch = self._torch
        self.last_belief, obs, motion = believe(self.world_model, obs)
        n = obs.batch_size
        if n != self.batch_size:
            self._build(n)
        threads = torch.get_num_threads()
        torch.set_num_threads(self.config.threads)
        try:
            with torch.no_grad():
                f, state = self._prepare(obs, motion, self.config.num_samples)
                self._mppi.command(state)  # the last sequence shifted one step on, then updated
                cmd = (self._mppi.U[:, 0] + f["nominal"]).numpy()
                best = torch.argmin(f["cost"], dim=1)
                rows = torch.arange(n)
                info = {"considered": f["considered"], "free": (f["min_clearance"] >= 0.0).sum(dim=1).numpy(),
                        "min_clearance": f["min_clearance"][rows, best].numpy(), "cost": f["cost"][rows, best].numpy()}
        finally:
            torch.set_num_threads(threads)
        self._counts["plans"] += n
        self._counts["infeasible"] += int((info["free"] == 0).sum())
        return speed_clip(cmd, self.v_max), info

    def evaluate(self, obs: Observation, commands: np.ndarray, motion: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """``(cost, min_clearance)`` [n,S] of velocity command sequences ``commands`` [n,S,T,3] (m/s; T the
        horizon's steps) flown from a validated ``obs`` with each row's ``motion`` (a belief's; None: the raw
        list): what MPPI weighs its samples by. Touches no decision state."""
        torch = self._torch
        commands = np.asarray(commands, dtype=np.float64)
        n, S = obs.batch_size, commands.shape[1] if commands.ndim == 4 else 0
        if commands.shape != (n, S, self.steps, 3):
            raise InputError(f"commands: expected shape {[n, S, self.steps, 3]}, got {list(commands.shape)}")
        with torch.no_grad():
            f, state = self._prepare(obs, motion, S)
            u = torch.from_numpy(np.ascontiguousarray(commands, dtype=np.float64)).reshape(n * S, self.steps, 3)
            u = u - f["nominal_rows"][:, None, :]
            x = state.repeat_interleave(S, dim=0)
            for t in range(self.steps):
                x = self._dynamics(x, u[:, t], t)
            self._horizon_cost()
        return f["cost"].numpy(), f["min_clearance"].numpy()

    def _act(self, obs: Observation) -> np.ndarray:
        return self._decide(obs)[0]

    def _act_with_trace(self, obs: Observation) -> tuple[np.ndarray, list[dict[str, Any]]]:
        cmd, info = self._decide(obs)
        traces = []
        for b in range(len(cmd)):
            traces.append({
                "controller": self.name, "samples": self.config.num_samples, "horizon_steps": self.steps,
                "bodies_considered": int(info["considered"][b]), "collision_free_samples": int(info["free"][b]),
                "best_sample_min_clearance": float(info["min_clearance"][b]),
                "best_sample_cost": float(info["cost"][b]), "command": cmd[b].tolist(),
            })
            if self.world_model is not None:
                traces[-1]["world_model"] = self.last_belief.describe(b, self.world.dt)
        return cmd, traces

    def stats(self) -> dict[str, int]:
        """Decisions planned, and those where every sampled sequence predicted a contact (``infeasible``), since
        reset."""
        return dict(self._counts)
