"""The one Controller contract shared by ERA and every baseline.

A controller sees observations only (never the world): ``act`` maps a batch of
:class:`~era.events.Observation` to velocity commands [B,3] in m/s with ``‖v‖ ≤ v_max``.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np

from ..events import Observation


class Controller(abc.ABC):
    """Reset with a seed, act on a batch, name itself, and explain a decision on request."""

    #: Method name used by ``era bench --methods`` and in result rows.
    name: str = "controller"
    #: The speed limit every command respects (m/s).
    v_max: float = 5.0

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        """Start a new episode for ``batch_size`` environments; stochastic controllers seed here."""
        self._rng = np.random.default_rng(seed)
        self.batch_size = batch_size

    @abc.abstractmethod
    def act(self, obs: Observation) -> np.ndarray:
        """Velocity commands [B,3] (m/s), finite, with norm at most ``v_max``."""

    def act_with_trace(self, obs: Observation) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """Commands plus one trace dict per environment saying why they were chosen.

        The default trace only names the controller; controllers with more to say override it.
        """
        return self.act(obs), [{"controller": self.name} for _ in range(obs.batch_size)]

    @property
    def bank_size(self) -> int | None:
        """Entries in the controller's knowledge bank, ``None`` for controllers without one."""
        return None

    @property
    def checkpoint_episodes(self) -> int | None:
        """Refinement episodes behind the controller's checkpoint; ``None`` for controllers without one."""
        return None

    def stats(self) -> dict[str, int]:
        """Counters since the last reset that reports may aggregate (e.g. filter rejections)."""
        return {}
