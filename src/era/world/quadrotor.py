"""A vectorised quadrotor between the velocity command and the motion (``WorldConfig.dynamics =
"quadrotor"``, ``era bench --dynamics quadrotor``).

Per substep ``h = dt / substeps``, for all B egos at once (units m, s):

1. the flight stack's velocity loop, PX4-like: ``e = v_cmd − v``, ``I ← I + e·h``,
   ``a_sp = K_p e + clip(K_i I, integral_limit) + g ẑ`` (separate horizontal / vertical gains);
2. the thrust-vector setpoint with limits, vertical first (PX4's priority): the vertical part is
   clipped to ``[min_thrust_to_weight, thrust_to_weight]·g``, the horizontal part to
   ``min(T_z·tan(tilt_max), sqrt(T_max² − T_z²))``;
3. the attitude / thrust response: the thrust vector (per unit mass) follows its setpoint as a
   first-order lag, exactly discretised, of time constant ``attitude_tau`` for its horizontal part
   (tilting) and ``thrust_tau`` for its vertical part (the motors), then held inside the same limits;
4. the motion: ``a = T − g ẑ − D·(v − w)`` (``D = diag(drag, drag, drag_z)``), ``v ← v + a·h``,
   ``p ← p + v·h`` (semi-implicit Euler, like the point model), with ``w`` the mean wind plus an Ornstein–Uhlenbeck gust per
   environment (seeded from the world's generator without drawing from it).

Yaw does not matter for a sphere and is not modelled. :mod:`tests.world.test_quadrotor` flies
the same velocity steps through RotorPy's ``cmd_vel`` multirotor and bounds the difference.
"""

from __future__ import annotations

import numpy as np

from era.world.config import GRAVITY, QuadrotorConfig


class Quadrotor:
    """The state and one step of B quadrotors (see the module docstring).

    Args:
        config: the vehicle and its velocity loop.
        dt: the world step (s).
        batch_size: B.
    """

    def __init__(self, config: QuadrotorConfig, dt: float, batch_size: int):
        self.config = config
        self.dt = float(dt)
        self.batch_size = int(batch_size)
        c = config
        self._h = self.dt / c.substeps
        self._kp = np.array([c.kp_xy, c.kp_xy, c.kp_z])
        self._ki = np.array([c.ki_xy, c.ki_xy, c.ki_z])
        self._lag = 1.0 - np.exp(-self._h / np.array([c.attitude_tau, c.attitude_tau, c.thrust_tau]))
        self._drag = np.array([c.drag, c.drag, c.drag_z])
        self._t_max = c.thrust_to_weight * GRAVITY
        self._t_min = c.min_thrust_to_weight * GRAVITY
        self._tan_tilt = np.tan(np.deg2rad(c.tilt_max_deg))
        self._gust_decay = np.exp(-self._h / c.gust_tau)
        self._gust_kick = c.gust_std * np.sqrt(1.0 - self._gust_decay ** 2)
        self._wind = np.asarray(c.wind, dtype=np.float64)
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        """Hover at rest: thrust = weight, integrators empty, gusts drawn from their stationary law
        by a generator spawned from ``rng``'s seed sequence (``rng``'s own stream is left untouched)."""
        B = self.batch_size
        self.thrust = np.zeros((B, 3))
        self.thrust[:, 2] = GRAVITY
        self.integral = np.zeros((B, 3))
        self.gust = np.zeros((B, 3))
        self.rng = None
        if self.config.gust_std > 0:
            seq = getattr(rng.bit_generator, "seed_seq", None)
            self.rng = np.random.default_rng(seq.spawn(1)[0] if seq is not None else 0)
            self.gust = self.rng.normal(0.0, self.config.gust_std, (B, 3))

    def limit(self, sp: np.ndarray) -> np.ndarray:
        """A thrust vector per unit mass [B,3] held inside the limits, vertical part first: ``T_z`` in
        ``[T_min, T_max]``, the horizontal part within ``min(T_z·tan(tilt_max), sqrt(T_max² − T_z²))``."""
        tz = np.clip(sp[:, 2], self._t_min, self._t_max)
        h_max = np.minimum(tz * self._tan_tilt, np.sqrt(np.maximum(self._t_max ** 2 - tz ** 2, 0.0)))
        hn = np.linalg.norm(sp[:, :2], axis=1)
        k = np.where(hn > h_max, h_max / np.maximum(hn, 1e-12), 1.0)
        out = np.empty_like(sp)
        out[:, :2] = sp[:, :2] * k[:, None]
        out[:, 2] = tz
        return out

    def thrust_setpoint(self, vel: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        """The velocity loop and the limits: the thrust-vector setpoint per unit mass [B,3] (m/s^2);
        advances the integrator by one substep."""
        c = self.config
        err = cmd - vel
        self.integral += err * self._h
        i_acc = self._ki * self.integral
        n = np.linalg.norm(i_acc, axis=1, keepdims=True)
        over = n > c.integral_limit
        if over.any():  # anti-windup: hold the integrator at the limit
            scale = np.where(over, c.integral_limit / np.maximum(n, 1e-12), 1.0)
            i_acc *= scale
            self.integral *= scale
        sp = self._kp * err + i_acc
        sp[:, 2] += GRAVITY
        return self.limit(sp)

    def step(self, pos: np.ndarray, vel: np.ndarray, cmd: np.ndarray) -> None:
        """Advance positions and velocities [B,3] in place by one world step under commands [B,3]."""
        c = self.config
        for _ in range(c.substeps):  # a few substeps, each vectorised over the batch
            sp = self.thrust_setpoint(vel, cmd)
            self.thrust = self.limit(self.thrust + self._lag * (sp - self.thrust))
            if self.rng is not None:
                self.gust = self.gust * self._gust_decay + self._gust_kick * self.rng.normal(size=self.gust.shape)
            air = vel - self._wind - self.gust
            acc = self.thrust - self._drag * air
            acc[:, 2] -= GRAVITY
            vel += acc * self._h
            pos += vel * self._h

    @property
    def tilt_deg(self) -> np.ndarray:
        """[B] current tilt of the thrust vector from vertical (deg)."""
        return np.rad2deg(np.arctan2(np.linalg.norm(self.thrust[:, :2], axis=1), self.thrust[:, 2]))


__all__ = ["Quadrotor"]
