"""Every spawner by name: the one place that lists the scenario families.

A family is a module of this package that defines ``FAMILY`` (:class:`~era.world.spawners.common.Family`:
its names, its factory, whether its names are benchmark blocks); adding one is that module and its
entry in ``FAMILIES``. The environment, the benchmark's blocks, their validation and the CLI's
choices all read ``SPAWNERS`` and ``BLOCKS``.
"""

from __future__ import annotations

from typing import Any

from era.errors import UnknownNameError
from era.world.sim import Spawner
from era.world.spawners import curriculum, expert, forks, manoeuvre, pursuit
from era.world.spawners.common import Family

#: ``none``: no spawner, the intruders are the caller's (a scenario's, or none at all).
NONE = Family(("none",), lambda name, difficulty, config: None, block=False)

#: Every scenario family, in the order their names are listed.
FAMILIES: tuple[Family, ...] = (expert.FAMILY, NONE, curriculum.FAMILY, forks.FAMILY, manoeuvre.FAMILY, pursuit.FAMILY)

#: Spawner name -> its family.
SPAWNERS: dict[str, Family] = {name: family for family in FAMILIES for name in family.names}

#: The names a benchmark block may take (``BenchConfig.blocks``), in the order they are listed.
BLOCKS: tuple[str, ...] = tuple(name for family in FAMILIES if family.block for name in family.names)


def make_spawner(name: str, difficulty: float | None = None, config: Any = None) -> Spawner | None:
    """A fresh spawner by name (``expert``, ``none``, a curriculum profile ``easy`` … ``extreme``, a fork
    block, …); ``config`` is the family's own config (None: its default). Unknown names raise UnknownNameError."""
    try:
        family = SPAWNERS[name]
    except KeyError:
        raise UnknownNameError("spawner", name, list(SPAWNERS)) from None
    return family.make(name, difficulty, config)
