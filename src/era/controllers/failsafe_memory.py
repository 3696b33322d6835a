"""The failsafe's per-row memory: each environment row's last good (valid, fresh) observation and
when it was taken, which steers the safe command while the row's input is bad."""

from __future__ import annotations

import numpy as np

from era.codes import EVENT_DIM
from era.world.events import Observation


class LastGood:
    """Last good observations of ``batch_size`` rows, events packed to the front so the memory is
    only as wide as the longest list; ``time`` [B] is when each was taken (``-inf``: none yet)."""

    def __init__(self, batch_size: int):
        self.batch_size = batch_size
        self.events = np.zeros((batch_size, 0, EVENT_DIM))
        self.mask = np.zeros((batch_size, 0), dtype=bool)
        self.ego = np.zeros((batch_size, 3))
        self.goal = np.zeros((batch_size, 3))
        self.time = np.full(batch_size, -np.inf)

    def remember(self, rows: np.ndarray, obs: Observation, taken: np.ndarray) -> None:
        """Keep ``obs`` (validated, one row per entry of ``rows``) as those rows' last good observation."""
        if rows.size == self.batch_size:  # every row good (the usual step): a copy of the batch
            self.events, self.mask = obs.events.copy(), obs.mask.copy()
            self.ego, self.goal = obs.ego_velocity.copy(), obs.goal_delta.copy()
            self.time = np.array(taken, dtype=np.float64)
            return
        order = np.argsort(~obs.mask, axis=1, kind="stable")
        ev = np.take_along_axis(obs.events, order[..., None], axis=1)
        mk = np.take_along_axis(obs.mask, order, axis=1)
        K, W = mk.shape[1], self.mask.shape[1]
        if K > W:
            self.events = np.pad(self.events, ((0, 0), (0, K - W), (0, 0)))
            self.mask = np.pad(self.mask, ((0, 0), (0, K - W)))
        self.events[rows] = 0.0
        self.mask[rows] = False
        self.events[rows, :K] = ev
        self.mask[rows, :K] = mk
        width = int(self.mask.sum(axis=1).max(initial=0))
        self.events, self.mask = self.events[:, :width], self.mask[:, :width]
        self.ego[rows] = obs.ego_velocity
        self.goal[rows] = obs.goal_delta
        self.time[rows] = taken

    def observation(self, rows: np.ndarray) -> Observation:
        """The remembered observation of ``rows``."""
        return Observation(self.events[rows], self.mask[rows], self.ego[rows], self.goal[rows])
