"""ERA: Event-Retrieve-Action, interpretable retrieval-based decisions for UAV avoidance.

``import era`` registers the Gymnasium environment ``era/UAVAvoid-v0`` and gives
:func:`era.load` (a checkpoint's deployed controller) and :func:`era.as_observation`; heavy
dependencies (torch, FAISS) load only when something needs them. See :mod:`era.api`.
"""

__version__ = "0.1.0"

ENV_ID = "era/UAVAvoid-v0"


def _register() -> None:
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="era.world.env:UAVAvoidEnv")


_register()


def _kernel_cache() -> None:
    from era.kernel_cache import configure

    configure()


_kernel_cache()


def load(checkpoint, method: str = "era", failsafe: bool = True, backend=None, failsafe_config=None):
    """The deployed controller of an ERA checkpoint (see :func:`era.api.load`)."""
    from era.api import load as _load

    return _load(checkpoint, method, failsafe, backend, failsafe_config)


def as_observation(obs):
    """An :class:`era.world.events.Observation` from the environment's observation dict (see
    :func:`era.world.events.as_observation`)."""
    from era.world.events import as_observation as _as

    return _as(obs)


__all__ = ["ENV_ID", "__version__", "as_observation", "load"]
