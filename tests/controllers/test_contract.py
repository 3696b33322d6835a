"""One contract, checked on every registered controller."""

import numpy as np
import pytest

from era.controllers.base import Controller
from era.controllers.registry import CONTROLLERS, make_controller
from era.errors import UnknownNameError
from utils import curriculum_observations


@pytest.fixture(scope="module")
def obs_batches():
    return curriculum_observations()


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_contract(name, obs_batches, controller_options):
    ctrl = make_controller(name, **controller_options(name))
    assert isinstance(ctrl, Controller) and ctrl.name == name
    ctrl.reset(seed=3, batch_size=6)
    first = [ctrl.act(o) for o in obs_batches]
    for cmd in first:
        assert cmd.shape == (6, 3) and np.isfinite(cmd).all()
        assert np.all(np.linalg.norm(cmd, axis=1) <= ctrl.v_max + 1e-9)
    ctrl.reset(seed=3, batch_size=6)
    again = [ctrl.act(o) for o in obs_batches]
    np.testing.assert_array_equal(np.stack(first), np.stack(again))  # deterministic under a seed
    ctrl.reset(seed=3, batch_size=6)  # controllers may carry state (MPC warm starts): replay
    for o in obs_batches[:-1]:
        ctrl.act(o)
    cmd, traces = ctrl.act_with_trace(obs_batches[-1])
    np.testing.assert_allclose(cmd, first[-1])
    assert len(traces) == 6 and all(t["controller"] == name for t in traces)


def test_unknown_method_is_refused():
    with pytest.raises(UnknownNameError, match="unknown method 'nope'; known: .*vpf"):
        make_controller("nope")


def test_era_methods_need_a_checkpoint():
    from era.errors import InputError

    with pytest.raises(InputError, match="needs a checkpoint"):
        make_controller("era")
    with pytest.raises(InputError, match="needs a trained model"):
        make_controller("bc")


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_malformed_observations_get_a_clear_error(name, controller_options):
    from era.errors import InputError
    from era.world.events import Observation

    ctrl = make_controller(name, **controller_options(name))
    ctrl.reset(0, 1)
    ev = np.zeros((1, 1, 13))
    ev[0, 0, 1] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        ctrl.act(Observation(ev, np.ones((1, 1), bool), np.zeros((1, 3)), np.ones((1, 3))))
    with pytest.raises(InputError, match="expected shape"):
        ctrl.act(Observation(np.zeros((1, 1, 12)), np.ones((1, 1), bool), np.zeros((1, 3)), np.ones((1, 3))))
