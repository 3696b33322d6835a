"""Controllers behind one contract, found by name.

``CONTROLLERS`` maps every method name ``era bench --methods`` accepts to a factory; the
contract test runs over all of them.
"""

from __future__ import annotations

from typing import Any, Callable

from ..errors import UnknownNameError
from .base import Controller
from .vpf import VPFController

CONTROLLERS: dict[str, Callable[..., Controller]] = {
    "vpf": lambda **options: VPFController(options.get("vpf_config")),
}


def make_controller(name: str, **options: Any) -> Controller:
    """Build the controller registered as ``name``; unknown names raise UnknownNameError."""
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise UnknownNameError("method", name, list(CONTROLLERS)) from None
    return factory(**options)


__all__ = ["CONTROLLERS", "Controller", "VPFController", "make_controller"]
