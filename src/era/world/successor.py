"""The kinematic successor of an event list: the lists one step later, predicted from the events alone
(a one-step kinematic update of every listed body and the ego), for training targets that need no simulator."""

from __future__ import annotations

import numpy as np

from era.codes import GROUND
from era.world.actions import speed_clip
from era.world.events import EGO_VEL, GOAL, REL_POS, REL_VEL, TYPE, Observation, plane_mask


def kinematic_successor(obs: Observation, command: np.ndarray, dt: float, a_max: float,
                        sensing_radius: float) -> Observation:
    """The event lists one step later, predicted from the events alone.

    The ego tracks ``command`` [B,3] (already clipped to v_max) under the acceleration limit;
    each intruder keeps its velocity; events that leave the sensing radius drop out. A plane's
    event stays straight below (above) the ego: only its ``Δp_z`` moves, by ``−v_z·dt``, and it
    drops out once the ego is ``sensing_radius`` away from the plane, as :func:`observe` decides.
    """
    v_ego = obs.ego_velocity
    v_new = v_ego + speed_clip(command - v_ego, a_max * dt)
    ev = obs.events.copy()
    v_int = ev[..., REL_VEL] + v_ego[:, None, :]
    ev[..., REL_POS] += (v_int - v_new[:, None, :]) * dt
    ev[..., REL_VEL] = v_int - v_new[:, None, :]
    goal = obs.goal_delta - v_new * dt
    ev[..., EGO_VEL] = v_new[:, None, :]
    ev[..., GOAL] = goal[:, None, :]
    plane = plane_mask(ev, obs.mask)
    ev[..., 1:3] *= ~plane[..., None]  # a plane's nearest point follows the ego sideways
    clearance = np.where(ev[..., TYPE] == GROUND, -ev[..., 3], ev[..., 3])
    in_range = np.where(plane, clearance, np.linalg.norm(ev[..., REL_POS], axis=-1)) < sensing_radius
    keep = obs.mask & in_range
    ev *= keep[..., None]
    return Observation(ev, keep, v_new, goal)
