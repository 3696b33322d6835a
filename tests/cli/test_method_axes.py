"""``era bench --forecast``, ``--warning-weights``, ``--search-trigger`` and ``--sensing-radius``: one row per rung,
weighting, trigger or radius, on the same episodes."""

import pytest

from era.cli.methods import method_specs
from era.controllers.registry import make_controller, weighted_search
from era.errors import ConfigError, InputError
from era.forecast.config import SearchConfig


def test_each_rung_and_weighting_is_a_row_of_the_methods_that_take_it():
    specs = method_specs(["vpf", "planner"], None, forecast=["cv", "tracked"], warning_weights=[1.0, 3.0])
    assert [s.label for s in specs] == ["vpf", "planner:cv", "planner:cv:w3", "planner", "planner:w3"]
    assert specs[-1].options == {"forecast": "tracked", "warning_weight": 3.0}


def test_a_rung_no_method_flies_or_an_unknown_rung_is_refused():
    with pytest.raises(InputError, match="--forecast"):
        method_specs(["vpf"], None, forecast=["tracked"])
    with pytest.raises(InputError, match="--forecast"):
        method_specs(["planner"], None, forecast=["psychic"])
    with pytest.raises(InputError, match="--warning-weights"):
        method_specs(["vpf"], None, warning_weights=[3.0])


def test_a_weighting_scales_the_warning_terms_only():
    base, w = SearchConfig(), weighted_search(10.0)
    assert (w.warning_cost, w.warning_depth_cost) == (10 * base.warning_cost, 10 * base.warning_depth_cost)
    assert w.collision_cost == base.collision_cost and w.progress_cost == base.progress_cost
    assert make_controller("planner", warning_weight=3.0).config.warning_cost == 3 * base.warning_cost
    with pytest.raises(ConfigError, match="warning_weight"):
        weighted_search(0.0)


def test_each_search_trigger_is_a_row_of_the_era_methods_with_a_check():
    specs = method_specs(["era", "era-paper", "planner"], "CKPT", search_triggers=["contact", "warning"])
    assert [s.label for s in specs] == ["era:contact", "era:warning", "era-paper", "planner"]
    assert specs[0].options == {"checkpoint": "CKPT", "backend": None, "search_trigger": "contact"}
    with pytest.raises(InputError, match="--search-trigger"):
        method_specs(["planner"], None, search_triggers=["contact"])
    with pytest.raises(InputError, match="--search-trigger"):
        method_specs(["era"], "CKPT", search_triggers=["always"])


def test_each_sensing_radius_is_a_row_of_the_oracle():
    specs = method_specs(["planner", "oracle"], None, sensing_radii=[5.0, 12.5])
    assert [s.label for s in specs] == ["planner", "oracle:5m", "oracle:12.5m"]
    assert specs[1].options == {"sensing_radius": 5.0}
    assert make_controller("oracle", **specs[1].options).config.sensing_radius == 5.0
    with pytest.raises(InputError, match="--sensing-radius"):
        method_specs(["planner"], None, sensing_radii=[5.0])
