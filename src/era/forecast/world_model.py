"""What a deployable controller believes each step: tracks, their motion models and their uncertainty.

:class:`WorldModel` is one stateful object per controller (``reset(batch)`` per episode): each step it
takes the observation and gives a :class:`Belief`, the filtered event list (:mod:`era.forecast.tracker`)
with each row's motion model and uncertainty (:mod:`era.forecast.motion`), which the forecast's
kernel reads as it is. The forecast ladder of the ablation is a :class:`~era.forecast.config.WorldModelConfig`
per rung (:data:`~era.forecast.config.FORECASTS`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from era.codes import GROUND, INTRUDER_TYPES, STATIC
from era.forecast.config import MODELS, WorldModelConfig
from era.forecast.motion import A0, ACCEL, GROWTH, MODEL, OMEGA, PARAMS, RADIUS, TURN_RATE, MotionModels, body_positions
from era.forecast.tracker import TrackedList, Tracker
from era.world.events import REL_POS, REL_VEL, TYPE, Observation, make_observation

#: The times ahead (s) at which a belief's description gives each body's forecast path.
PATH_TIMES = np.round(np.arange(1, 7) * 0.25, 2)


@dataclass(frozen=True)
class Belief:
    """One step's belief: the list the forecast reads and, per row, its motion (None: every row at its
    listed velocity, no uncertainty: the raw list's forecast)."""

    observation: Observation
    motion: np.ndarray | None  # [B,K,PARAMS] each row's model (era.forecast.motion.PARAM_NAMES)
    tracked: TrackedList | None  # the tracker's view (None: the raw list)

    def describe(self, b: int, dt: float = 0.05) -> list[dict]:
        """Environment ``b``'s believed bodies, nearest first, as a trace keeps them: type, position and
        velocity (relative to the ego; m, m/s), track slot, whether it coasts, model and its terms, the
        uncertainty radius now and its growth (m, m/s), and its forecast ``path`` [PATH_TIMES] with the
        uncertainty radius ``path_radius`` at each time (relative to the ego's position now; the altitude
        bands aside)."""
        obs, m = self.observation, self.motion
        vel = obs.events[b, :, REL_VEL] + obs.ego_velocity[b]
        params = np.zeros((obs.mask.shape[1], PARAMS)) if m is None else m[b]
        paths = body_positions(obs.events[b, :, REL_POS], vel, params, PATH_TIMES, dt,
                               np.broadcast_to(obs.ego_velocity[b], vel.shape))
        names = {code: name for name, code in INTRUDER_TYPES.items()}
        out = []
        for j in np.flatnonzero(obs.mask[b] & (obs.events[b, :, TYPE] < GROUND)):
            row = {"type": names[int(obs.events[b, j, TYPE])], "rel_pos": obs.events[b, j, REL_POS].round(3).tolist(),
                   "rel_vel": obs.events[b, j, REL_VEL].round(3).tolist(), "track": None, "coasting": False,
                   "model": "cv", "radius": 0.0, "growth": 0.0}
            if self.tracked is not None:
                row["track"], row["coasting"] = int(self.tracked.track[b, j]), bool(self.tracked.coasting[b, j])
            if m is not None:
                p = m[b, j]
                row.update(model=MODELS[int(p[MODEL])], radius=round(float(p[RADIUS]), 3),
                           growth=round(float(p[GROWTH]), 3))
                if row["model"] == "sway":
                    w = float(p[OMEGA])
                    row.update(sway_hz=round(w / (2 * np.pi), 3),
                               sway_amplitude=round(float(np.linalg.norm(p[A0:A0 + 6].reshape(2, 3), axis=1).max()) / w, 3))
                elif row["model"] == "turn":
                    row.update(turn_rate_deg=round(float(np.degrees(p[TURN_RATE])), 2), accel=round(float(p[ACCEL]), 3))
                elif row["model"] == "pursuit":
                    row.update(pursuit_rate_deg=round(float(np.degrees(p[TURN_RATE])), 2),
                               speed=round(float(np.linalg.norm(vel[j])), 3))
            if obs.events[b, j, TYPE] == STATIC:
                paths[j] = obs.events[b, j, REL_POS]
            row["path"] = paths[j].round(3).tolist()
            row["path_radius"] = (row["radius"] + row["growth"] * PATH_TIMES).round(3).tolist()
            out.append(row)
        return out


class WorldModel:
    """The forecast's inputs from a stream of observations (per-row state, reset per episode)."""

    def __init__(self, config: WorldModelConfig | None = None, dt: float = 0.05):
        self.config = config or WorldModelConfig()
        self.dt = float(dt)
        self.tracker = Tracker(self.config.tracker, self.dt)
        self.motion = None if self.config.motion is None else MotionModels(self.config.motion, self.dt)

    def reset(self, batch_size: int = 1) -> None:
        """A new episode in each of ``batch_size`` environments."""
        self.tracker.reset(batch_size)
        if self.motion is not None:
            self.motion.reset(batch_size, self.config.tracker.max_tracks)

    def step(self, obs: Observation) -> Belief:
        """Take one step's validated observation; returns what the forecast should believe."""
        tracked = self.tracker.step(obs)
        if not self.config.tracks:  # the raw list, with the remembered ground where it is unlisted
            listed = (obs.mask & (obs.events[..., TYPE] == GROUND)).any(axis=1)
            if not self.config.tracker.remember_ground or listed.all():
                return Belief(obs, None, None)
            return Belief(_with_ground(obs, tracked.observation, listed), None, None)
        radius = tracked.uncertainty if self.config.uncertainty else None
        if self.motion is not None:
            self.motion.observe(self.tracker)
            params = self.motion.rows(tracked.track, radius)
            if not self.config.uncertainty:
                params[..., GROWTH] = 0.0
        else:
            params = np.zeros((*tracked.track.shape, PARAMS))
            if radius is not None:
                params[..., RADIUS] = radius
        return Belief(tracked.observation, params, tracked)


def believe(world_model: WorldModel | None, obs: Observation) -> tuple[Belief | None, Observation, np.ndarray | None]:
    """What a controller that forecasts decides on: ``(belief, observation, motion)``, the world model's belief
    of ``obs`` stepped once (its list and each row's motion parameters), or with no world model the raw list
    (``(None, obs, None)``)."""
    if world_model is None:
        return None, obs, None
    belief = world_model.step(obs)
    return belief, belief.observation, belief.motion


def _with_ground(obs: Observation, tracked: Observation, listed: np.ndarray) -> Observation:
    """``obs`` with the tracker's ground row added to the environments that list none (``~listed``)."""
    add = tracked.mask & (tracked.events[..., TYPE] == GROUND) & ~listed[:, None]
    row = np.where(add[..., None], tracked.events, 0.0).sum(axis=1)  # at most one ground row each
    events = np.concatenate([obs.events, row[:, None]], axis=1)
    mask = np.concatenate([obs.mask, add.any(axis=1)[:, None]], axis=1)
    return make_observation(events, mask, obs.ego_velocity, obs.goal_delta)


__all__ = ["Belief", "WorldModel", "believe"]
