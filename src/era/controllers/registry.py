"""The controller registry: every method ``era bench --methods`` accepts, found by name.

``CONTROLLERS`` maps each name to a :class:`ControllerSpec`: how to build it and the keyword
options it takes (``checkpoint`` / ``backend`` for ERA methods, ``forecast`` / ``perception`` for those that
forecast the event list (ERA's check, the planner and ``mppi``: a rung of :data:`era.forecast.config.FORECASTS`, the
world model ``tracked`` by default, ``cv`` the raw list), ``model`` for BC and PPO,
``sensing_radius`` / ``oracle_config`` for the privileged ``oracle``, ``vpf_config`` for ``vpf``).
:func:`make_controller` refuses an option the method does not take, so a misspelt option is an
error, never silently dropped. A new controller is its own module plus one ``ControllerSpec``
line below; the contract test (``tests/controllers/test_contract.py``) then checks it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache, partial
from typing import Any, Callable

from era.controllers.base import Controller
from era.controllers.config import OracleConfig
from era.controllers.era import ERAController
from era.controllers.mlp import MLPController, MLPPolicy, load_policy
from era.controllers.mpc import MPCController
from era.controllers.mppi import MPPIController
from era.controllers.oracle import OracleController
from era.controllers.planner import PlannerController
from era.controllers.vpf import VPFController
from era.errors import ConfigError, InputError, UnknownNameError
from era.forecast.config import SearchConfig, WorldModelConfig, forecast_config
from era.retrieval.checkpoint import Checkpoint, load
from era.world.config import PerceptionConfig, VPFConfig
from era.world.perception import perception_preset

#: What a missing required option is, said in the CLI's words (``{name}``: the method).
_NEEDS = {"checkpoint": "a checkpoint (--checkpoint DIR)", "model": "a trained model (--models {name}=DIR)"}
#: Shared callers (``era explain --checkpoint``, the test fixtures) hand every method the checkpoint.
_SHARED = frozenset({"checkpoint"})


@dataclass(frozen=True)
class ControllerSpec:
    """A registered method: its builder, the options it takes, and what it is."""

    name: str
    """The method name (``era bench --methods``, result rows)."""
    build: Callable[..., Controller]
    """Called with the given options that are in ``options``."""
    options: tuple[str, ...] = ()
    """The keyword options the builder takes."""
    privileged: bool = False
    """It sees the world's true state (the ``oracle``): a ceiling, never deployable."""
    needs: str | None = None
    """The option it cannot be built without (``None``-valued counts as missing)."""
    doc: str = ""
    """One line for listings."""
    ignores: frozenset[str] = _SHARED
    """Options accepted and dropped: the checkpoint that shared callers give every method."""

    def __post_init__(self) -> None:
        if self.needs is not None and self.needs not in self.options:
            raise ValueError(f"{self.name}: needs {self.needs!r} is not one of its options {self.options}")

    def make(self, **options: Any) -> Controller:
        """Build it; unknown options and a missing required one raise :class:`InputError`."""
        unknown = sorted(set(options) - set(self.options) - self.ignores)
        if unknown:
            takes = ", ".join(self.options) or "none"
            raise InputError(f"method {self.name!r}: unknown option(s) {', '.join(map(repr, unknown))} "
                             f"(its options: {takes})")
        if self.needs is not None and options.get(self.needs) is None:
            need = _NEEDS.get(self.needs, f"the option {self.needs!r}").format(name=self.name)
            raise InputError(f"method {self.name!r} needs {need}")
        return self.build(**{k: v for k, v in options.items() if k in self.options})


@lru_cache(maxsize=4)
def _checkpoint(path: str, backend: str | None) -> Checkpoint:
    return load(path, backend)


def _era(checkpoint: str, backend: str | None = None, perception: str | PerceptionConfig | None = None,
         forecast: str = "tracked", *, name: str, **overrides: Any) -> Controller:
    """An ERA method whose check forecasts the world model of ``forecast`` (``cv``: the raw list)."""
    return ERAController(_checkpoint(str(checkpoint), backend), name=name,
                         world_model=_world_model(forecast, perception), **overrides)


@lru_cache(maxsize=8)
def _policy(path: str, kind: str) -> MLPPolicy:
    return load_policy(path, kind)


def _mlp(model: str, *, name: str) -> Controller:
    return MLPController(_policy(str(model), name), name)


def _vpf(vpf_config: VPFConfig | None = None) -> Controller:
    return VPFController(vpf_config)


def _vpf_paper() -> Controller:
    return VPFController(VPFConfig.paper(), name="vpf-paper")


def _oracle(sensing_radius: float | None = None, oracle_config: OracleConfig | None = None) -> Controller:
    return OracleController(oracle_config, sensing_radius=sensing_radius)


#: The options every ERA method takes: the checkpoint, its index, the sensor and forecast of its check, and when
#: its wide search runs (``VerifyConfig.search_trigger``; default: the checkpoint's).
_ERA = ("checkpoint", "backend", "perception", "forecast", "search_trigger")
#: ... and those of an ERA method without a check, which forecasts nothing.
_UNCHECKED = ("checkpoint", "backend")


def _world_model(forecast: str, perception: str | PerceptionConfig | None) -> WorldModelConfig | None:
    """The world model of a forecast rung (:data:`~era.forecast.config.FORECASTS`) for a sensor: its noise
    and latency from ``perception`` (a preset name or a config)."""
    return forecast_config(forecast, perception_preset(perception) if isinstance(perception, str) else perception)


def weighted_search(warning_weight: float = 1.0) -> SearchConfig:
    """The planner's search with its warning terms (per step and per metre inside the warning distance)
    scaled by ``warning_weight``: a more cautious planner buys success with time."""
    if not (isinstance(warning_weight, (int, float)) and not isinstance(warning_weight, bool)
            and math.isfinite(warning_weight) and warning_weight > 0):
        raise ConfigError("warning_weight", warning_weight, "a finite number > 0")
    base = SearchConfig()
    return replace(base, warning_cost=base.warning_cost * warning_weight,
                   warning_depth_cost=base.warning_depth_cost * warning_weight)


def _mppi(perception: str | PerceptionConfig | None = None, forecast: str = "tracked") -> MPPIController:
    """MPPI on the world model of ``forecast`` (``cv``: the raw list), with the planner's cost."""
    return MPPIController(world_model=_world_model(forecast, perception))


def _planner(perception: str | PerceptionConfig | None = None, forecast: str = "tracked",
             warning_weight: float = 1.0) -> PlannerController:
    """The planner on the world model of ``forecast`` (``cv``: the raw list)."""
    return PlannerController(weighted_search(warning_weight), world_model=_world_model(forecast, perception))


CONTROLLERS: dict[str, ControllerSpec] = {s.name: s for s in (
    ControllerSpec("vpf", _vpf, ("vpf_config",), doc="the virtual-potential-field teacher"),
    ControllerSpec("vpf-paper", _vpf_paper, doc="the authors' VPF, blind to the ground and a ceiling"),
    ControllerSpec("era", partial(_era, name="era"), _ERA, needs="checkpoint",
                   doc="ERA from a checkpoint, its check on the world model's forecast (deployed)",
                   ignores=frozenset()),
    ControllerSpec("era-nocws", partial(_era, name="era-nocws", cws=False), _ERA, needs="checkpoint",
                   doc="ERA without cluster-weighted selection", ignores=frozenset()),
    ControllerSpec("era-nofilter", partial(_era, name="era-nofilter", stability_filter=False), _ERA,
                   needs="checkpoint", doc="ERA without the stability filter", ignores=frozenset()),
    ControllerSpec("era-unverified", partial(_era, name="era-unverified", verify=False, forecast="cv"), _UNCHECKED,
                   needs="checkpoint",
                   doc="ERA without the forecast's check of its candidates", ignores=frozenset()),
    ControllerSpec("era-verified", partial(_era, name="era-verified", verify=True), _ERA, needs="checkpoint",
                   doc="ERA with the forecast's check of its candidates on, whatever the checkpoint says (the "
                       "paper's ERA, verified)", ignores=frozenset()),
    ControllerSpec("era-paper", partial(_era, name="era-paper", paper=True, forecast="cv"), _UNCHECKED,
                   needs="checkpoint",
                   doc="the paper's ERA on the checkpoint's bank: no reliability gate, coverage fallback or check",
                   ignores=frozenset()),
    ControllerSpec("era-nosearch", partial(_era, name="era-nosearch", search=False), _ERA, needs="checkpoint",
                   doc="ERA verified without the wide search", ignores=frozenset()),
    ControllerSpec("era-seeded", partial(_era, name="era-seeded", search_trigger="warning",
                                         search_candidates="seeded"), _ERA, needs="checkpoint",
                   doc="ERA whose wide search runs on warning and scores a quarter of the planner's candidates: a "
                       "coarse ring and perturbations of the best retrieved ones", ignores=frozenset()),
    ControllerSpec("bc", partial(_mlp, name="bc"), ("model",), needs="model", doc="behaviour-cloned MLP policy"),
    ControllerSpec("ppo", partial(_mlp, name="ppo"), ("model",), needs="model", doc="PPO-trained MLP policy"),
    ControllerSpec("mpc", MPCController, doc="acados model predictive control"),
    ControllerSpec("planner", _planner, ("perception", "forecast", "warning_weight"),
                   doc="the oracle's search on the world model's forecast of the event list: tracks, motion models "
                       "and uncertainty, its sensor model the benchmark's (deployable)"),
    ControllerSpec("mppi", _mppi, ("perception", "forecast"),
                   doc="pytorch-mppi's sampling MPC on the planner's world model and cost: the same forecast, another "
                       "optimiser (deployable)"),
    ControllerSpec("oracle", _oracle, ("sensing_radius", "oracle_config"), privileged=True,
                   doc="privileged planner on the true state: the ceiling, never deployable"),
)}


def make_controller(name: str, **options: Any) -> Controller:
    """Build the controller registered as ``name`` with ``options`` (see :class:`ControllerSpec`).

    Raises:
        UnknownNameError: no method of that name.
        InputError: an option the method does not take, or its required option missing.
    """
    try:
        spec = CONTROLLERS[name]
    except KeyError:
        raise UnknownNameError("method", name, list(CONTROLLERS)) from None
    return spec.make(**options)


__all__ = ["CONTROLLERS", "ControllerSpec", "make_controller"]
