"""Controllers behind one contract, found by name.

``CONTROLLERS`` maps every method name ``era bench --methods`` accepts to a factory taking
keyword options (``checkpoint`` for ERA methods, ``model`` for BC and PPO, an optional
``sensing_radius`` for the privileged ``oracle``); the contract test
runs over all of them.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, Callable

from ..config import VPFConfig
from ..errors import InputError, UnknownNameError
from .base import Controller
from .failsafe import Failsafe
from .vpf import VPFController


@lru_cache(maxsize=4)
def _checkpoint(path: str, backend: str | None):
    from ..checkpoint import load

    return load(path, backend)


def _era(name: str, **overrides: Any) -> Callable[..., Controller]:
    def factory(checkpoint: str | None = None, backend: str | None = None, **_: Any) -> Controller:
        from ..policy import ERAController

        if checkpoint is None:
            raise InputError(f"method {name!r} needs a checkpoint (--checkpoint DIR)")
        return ERAController(_checkpoint(str(checkpoint), backend), name=name, **overrides)

    return factory


@lru_cache(maxsize=8)
def _policy(path: str, kind: str):
    from ..mlp import load_policy

    return load_policy(path, kind)


def _mlp(name: str) -> Callable[..., Controller]:
    def factory(model: str | None = None, **_: Any) -> Controller:
        from ..mlp import MLPController

        if model is None:
            raise InputError(f"method {name!r} needs a trained model (--models {name}=DIR)")
        return MLPController(_policy(str(model), name), name)

    return factory


def _oracle(sensing_radius: float | None = None, oracle_config: Any = None, **_: Any) -> Controller:
    from .oracle import OracleController

    return OracleController(oracle_config, sensing_radius=sensing_radius)


def _mpc(**options: Any) -> Controller:
    from .mpc import MPCController

    return MPCController()


CONTROLLERS: dict[str, Callable[..., Controller]] = {
    "vpf": lambda **options: VPFController(options.get("vpf_config")),
    "vpf-paper": lambda **options: VPFController(VPFConfig.paper(), name="vpf-paper"),  # blind to the ground
    "era": _era("era"),
    "era-nocws": _era("era-nocws", cws=False),
    "era-nofilter": _era("era-nofilter", stability_filter=False),
    "bc": _mlp("bc"),
    "ppo": _mlp("ppo"),
    "mpc": _mpc,
    "oracle": _oracle,  # privileged (sees the true state): the ceiling, never deployable
}


def make_controller(name: str, **options: Any) -> Controller:
    """Build the controller registered as ``name``; unknown names raise UnknownNameError."""
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise UnknownNameError("method", name, list(CONTROLLERS)) from None
    return factory(**options)


__all__ = ["CONTROLLERS", "Controller", "Failsafe", "VPFController", "make_controller"]
