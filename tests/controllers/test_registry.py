"""The typed registry: every method a ControllerSpec, misspelt options refused, shared options ignored."""

import pytest

from era.controllers.base import Controller
from era.controllers.registry import CONTROLLERS, ControllerSpec, make_controller
from era.controllers.vpf import VPFController
from era.errors import InputError
from era.world.config import VPFConfig


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_every_spec_says_what_its_controller_is(name, controller_options):
    spec = CONTROLLERS[name]
    assert isinstance(spec, ControllerSpec) and spec.name == name and spec.doc
    ctrl = make_controller(name, **controller_options(name))
    assert ctrl.privileged == spec.privileged


def test_a_misspelt_option_is_refused_naming_the_method_and_the_option(tiny_checkpoint):
    with pytest.raises(InputError, match=r"method 'vpf': unknown option\(s\) 'vpf_cofig' \(its options: vpf_config\)"):
        make_controller("vpf", vpf_cofig=VPFConfig())
    with pytest.raises(InputError, match="method 'era': unknown option.*'model'"):
        make_controller("era", checkpoint=str(tiny_checkpoint[0]), model="x")
    with pytest.raises(InputError, match="method 'mpc': unknown option.*'sensing_radius'.*none"):
        make_controller("mpc", sensing_radius=5.0)


def test_the_shared_checkpoint_is_ignored_by_methods_without_one(tiny_checkpoint):
    assert isinstance(make_controller("vpf", checkpoint=str(tiny_checkpoint[0])), VPFController)
    assert make_controller("oracle", checkpoint=None, sensing_radius=2.0).config.sensing_radius == 2.0


def test_a_spec_is_one_line():
    class Still(Controller):
        name = "still"

        def _act(self, obs):
            raise NotImplementedError

    spec = ControllerSpec("still", Still, doc="never moves")
    assert isinstance(spec.make(checkpoint="ignored"), Still)
    with pytest.raises(InputError, match="method 'still' needs the option 'speed'"):
        ControllerSpec("still", Still, ("speed",), needs="speed").make()
    with pytest.raises(ValueError, match="needs 'speed' is not one of its options"):
        ControllerSpec("still", Still, needs="speed")
