"""The one Controller contract shared by ERA and every baseline.

A controller sees observations only (never the world): ``act`` maps a batch of
:class:`~era.world.events.Observation` to velocity commands [B,3] in m/s with ``‖v‖ ≤ v_max``. The
Gymnasium environment's observation dict is accepted too. ``act`` validates its input once, through
:func:`era.world.events.validate` (which converts the dict, so bad input raises a clear InputError),
and hands the validated observation to ``_act``: that is what a controller implements.
"""

from __future__ import annotations

import abc
from typing import Any, Mapping

import numpy as np

from era.world.config import WorldConfig
from era.world.events import Observation, validate


class Controller(abc.ABC):
    """Reset with a seed, act on a batch, name itself, and explain a decision on request."""

    #: Method name used by ``era bench --methods`` and in result rows.
    name: str = "controller"
    #: The speed limit every command respects (m/s).
    v_max: float = WorldConfig().v_max
    #: A privileged planner (the ``oracle``): the episode runner hands it the world's true state
    #: through :meth:`see` before every decision. Deployable controllers leave this false.
    privileged: bool = False

    def see(self, truth: Any) -> None:
        """Receive the true state (an ``era.world.state.Truth``) for the next decision; privileged only."""
        raise NotImplementedError(f"{self.name} is not a privileged controller")

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        """Start a new episode for ``batch_size`` environments; stochastic controllers seed here."""
        self._rng = np.random.default_rng(seed)
        self.batch_size = batch_size

    def act(self, obs: Observation | Mapping) -> np.ndarray:
        """Velocity commands [B,3] (m/s), finite, with norm at most ``v_max``, for ``obs`` (validated here)."""
        return self._act(validate(obs))

    def act_with_trace(self, obs: Observation | Mapping) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """Commands plus one trace dict per environment saying why they were chosen (``obs`` validated here)."""
        return self._act_with_trace(validate(obs))

    @abc.abstractmethod
    def _act(self, obs: Observation) -> np.ndarray:
        """The commands for a validated observation: what a controller implements."""

    def _act_with_trace(self, obs: Observation) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """Commands and traces for a validated observation. The default trace only names the
        controller; controllers with more to say override it."""
        return self._act(obs), [{"controller": self.name} for _ in range(obs.batch_size)]

    def row_fields(self) -> dict[str, Any]:
        """Extra result-row columns this controller fills (e.g. ERA's ``bank_size``); none by default."""
        return {}

    def stats(self) -> dict[str, int]:
        """Counters since the last reset that reports may aggregate (e.g. filter rejections)."""
        return {}
