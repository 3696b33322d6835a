"""Spawners keep a world's intruders alive, one module per scenario family (``expert``, ``curriculum``,
``forks``), found by name through :mod:`era.world.spawners.registry`."""
