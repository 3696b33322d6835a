import numpy as np
import pytest

from era.errors import UnknownNameError
from era.world.config import WorldConfig
from era.world.sim import World
from era.world.spawners.config import BEHAVIOUR_BLOCKS, PROFILES
from era.world.spawners.forks import FORK_BLOCKS
from era.world.spawners.registry import BLOCKS, SPAWNERS, make_spawner


def test_every_registered_spawner_builds_and_fills_a_world():
    for name in SPAWNERS:
        world = World(WorldConfig(), 2, make_spawner(name))
        world.reset(np.random.default_rng(0))
        for _ in range(20):  # a fork encounter comes after ForkConfig.first_delay (0.5 s)
            world.step(np.zeros((2, 3)))
        assert (world.state.active.sum(axis=1) == 0).all() == (name == "none"), name


def test_blocks_are_the_profiles_then_the_fork_blocks_then_the_behaviour_blocks():
    assert BLOCKS == (*PROFILES, *FORK_BLOCKS, *BEHAVIOUR_BLOCKS)
    assert set(BLOCKS) <= set(SPAWNERS) and "expert" in SPAWNERS and "expert" not in BLOCKS


def test_an_unknown_spawner_is_refused_by_name():
    with pytest.raises(UnknownNameError, match="nope"):
        make_spawner("nope")
