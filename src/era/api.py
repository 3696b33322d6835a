"""The Python API: load a deployed controller, fly it in the Gymnasium environment.

``import era`` registers ``era/UAVAvoid-v0`` (so ``gymnasium.make`` finds it) and stays light:
NumPy and Gymnasium only; torch and FAISS are never imported by it. ::

    import gymnasium as gym
    import era

    env = gym.make("era/UAVAvoid-v0", spawner="medium")
    controller = era.load("runs/demo/era0")       # ERA inside era.controllers.failsafe.Failsafe
    obs, info = env.reset(seed=0)
    done = False
    while not done:                                # act() takes the env's observation dict
        obs, reward, terminated, truncated, info = env.step(controller.act(obs)[0])
        done = terminated or truncated
    print(f"goal distance {info['goal_distance']:.1f} m")
"""

from __future__ import annotations

import os
from typing import Any


def load(checkpoint: str | os.PathLike, method: str = "era", failsafe: bool = True, backend: str | None = None,
         failsafe_config: Any = None, forecast: str = "tracked") -> Any:
    """The deployed controller of an ERA checkpoint.

    Args:
        checkpoint: a checkpoint directory (``era pretrain`` / ``era refine`` output).
        method: ``era``, or an ablation: ``era-nocws``, ``era-nofilter``.
        failsafe: wrap it in :class:`era.controllers.failsafe.Failsafe` (bad input gives a safe
            command, never an exception); ``False`` returns the bare
            :class:`era.controllers.era.ERAController`.
        backend: override the checkpoint's retrieval index (``exact``, ``hnsw``, ...).
        failsafe_config: an :class:`era.controllers.config.FailsafeConfig` for the wrapper.
        forecast: what the check forecasts, a rung of :data:`era.forecast.config.FORECASTS`: the world
            model (``tracked``, deployed: tracks, motion models, uncertainty, kept from call to call until
            ``reset``) or the raw event list of each call (``cv``).

    Returns:
        A :class:`era.controllers.base.Controller`: ``act(obs)`` takes an
        :class:`era.world.events.Observation` or the environment's observation dict and returns
        velocity commands [B,3] (m/s); ``act_with_trace`` also says why.
    """
    from era.controllers.era import ERAController
    from era.errors import InputError
    from era.forecast.config import forecast_config
    from era.retrieval.checkpoint import load as load_checkpoint

    ablations = {"era": {}, "era-nocws": {"cws": False}, "era-nofilter": {"stability_filter": False}}
    if method not in ablations:
        raise InputError(f"method: expected one of {', '.join(ablations)}, got {method!r}")
    controller = ERAController(load_checkpoint(checkpoint, backend), name=method, world_model=forecast_config(forecast),
                               **ablations[method])
    if not failsafe:
        return controller
    from era.controllers.failsafe import Failsafe

    return Failsafe(controller, failsafe_config)


__all__ = ["load"]
