"""The search's config and the oracle's: each name says what it sets, and configs written before the
search had a config of its own read as they did."""

import pytest

from conftest import needs_kernel_order
from era.config import from_dict, to_dict
from era.controllers.config import OracleConfig
from era.controllers.planner import PlannerController
from era.errors import ConfigError
from era.forecast.config import SearchConfig
from era.retrieval.config import ERAConfig, VerifyConfig
from era.train.config import DatasetConfig

#: The fields an OracleConfig was written with before the split (the search's, and the sensing radius).
ORACLE_FIELDS_BEFORE = {"horizon", "check_every", "elevations_deg", "ring_sizes", "speeds", "collision_cost",
                        "collision_depth_cost", "warning_cost", "warning_depth_cost", "discount", "progress_cost",
                        "nominal_cost", "smoothness_cost", "margin", "sensing_radius", "nominal"}


@pytest.mark.parametrize("field,value", [("horizon", 0.0), ("check_every", 0), ("ring_sizes", (24,)),
                                         ("speeds", ()), ("discount", 1.5), ("warning_cost", -1.0), ("margin", -0.1),
                                         ("elevations_deg", (0.0, 95.0, 0, 0, 0, 0, 0))])
def test_the_search_config_refuses_bad_values_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        SearchConfig(**{field: value})


def test_the_oracles_config_is_the_search_it_flies_and_its_sensing_radius_written_as_before():
    oracle = OracleConfig(margin=0.2, horizon=1.0, sensing_radius=5.0)
    assert oracle.search == SearchConfig(margin=0.2, horizon=1.0) and type(oracle.search) is SearchConfig
    assert set(to_dict(oracle)) == ORACLE_FIELDS_BEFORE and from_dict(OracleConfig, to_dict(oracle)) == oracle
    assert "sensing_radius" not in to_dict(SearchConfig())
    with pytest.raises(ConfigError, match="sensing_radius"):
        OracleConfig(sensing_radius=-5.0)
    data = DatasetConfig(teacher="planner")
    assert from_dict(DatasetConfig, to_dict(data)) == data and set(to_dict(data)["oracle"]) == ORACLE_FIELDS_BEFORE


def test_the_planner_and_the_verification_take_the_search_alone():
    assert PlannerController().config == SearchConfig() and VerifyConfig().planner == SearchConfig()
    assert PlannerController(OracleConfig(margin=0.2).search).config.margin == 0.2
    with pytest.raises(ConfigError, match="config"):
        PlannerController(OracleConfig())
    with pytest.raises(ConfigError, match="planner"):
        VerifyConfig(planner=OracleConfig())


@pytest.mark.parametrize("sensing_radius", [None, 5.0])
def test_a_verification_written_with_the_oracles_sensing_radius_reads_as_its_search(sensing_radius):
    """The verification's config was an OracleConfig, whose sensing radius it never read (its forecast
    keeps to ``EventConfig.sensing_radius``): a file that carries one reads it and drops it."""
    search = SearchConfig(margin=0.1, check_every=2)
    written = to_dict(ERAConfig(verification=VerifyConfig(planner=search)))
    written["verification"]["planner"]["sensing_radius"] = sensing_radius
    era = from_dict(ERAConfig, written)
    assert era.verification.planner == search and type(era.verification.planner) is SearchConfig
    with pytest.raises(ConfigError, match="SearchConfig.sensing_raduis"):  # a misspelt field is still refused
        from_dict(SearchConfig, {"sensing_raduis": 5.0})


def test_a_verification_written_before_its_search_trigger_existed_reads_as_it_flew():
    """The wide search's trigger is ``warning`` by default now; a file without the field flew ``contact``."""
    written = to_dict(VerifyConfig())
    assert VerifyConfig().search_trigger == "warning" and from_dict(VerifyConfig, written) == VerifyConfig()
    del written["search_trigger"]
    assert from_dict(VerifyConfig, written).search_trigger == "contact"
    era = to_dict(ERAConfig())
    del era["verification"]["search_trigger"]
    assert from_dict(ERAConfig, era).verification.search_trigger == "contact"


def _numpy_candidates(goal_delta, ego_vel, config, pattern, v_max):
    """The search's commands as NumPy arrays, the way they were written before the compiled pass."""
    import numpy as np

    from era.world.actions import nominal_velocity, speed_clip

    B = goal_delta.shape[0]
    yaw = np.arctan2(goal_delta[:, 1], goal_delta[:, 0])
    c, s, zero = np.cos(yaw), np.sin(yaw), np.zeros(B)
    frame = np.stack([np.stack([c, s, zero], axis=1), np.stack([-s, c, zero], axis=1),
                      np.tile([0.0, 0.0, 1.0], (B, 1))], axis=1)
    dirs = np.einsum("dj,bjk->bdk", pattern, frame)
    sampled = (np.asarray(config.speeds)[None, :, None, None] * dirs[:, None]).reshape(B, -1, 3)
    fixed = np.stack([nominal_velocity(goal_delta, config.nominal), ego_vel, np.zeros((B, 3))], axis=1)
    return speed_clip(np.concatenate([fixed, sampled], axis=1), v_max)


@needs_kernel_order
def test_the_search_candidates_are_the_numpy_arrays_bit_for_bit():
    """The compiled candidates equal the array expression, signs of zero included, on goals along the axes
    (where the heading frame's products vanish) and anywhere else, under and over the speed limit."""
    import numpy as np

    from era.forecast.search import direction_pattern, search_candidates, seeded_candidates

    rng = np.random.default_rng(3)
    cfg = SearchConfig()
    pattern = direction_pattern(cfg)
    for trial in range(200):
        g = rng.normal(size=(3, 3)) * rng.uniform(0.05, 60.0)
        g[0, trial % 3] = 0.0
        g[1, :2] = 0.0 if trial % 2 else -0.0
        v = rng.normal(size=(3, 3)) * 3.0
        v_max = (3.0, 5.0, 100.0)[trial % 3]
        assert search_candidates(g, v, cfg, pattern, v_max).tobytes() == \
            _numpy_candidates(g, v, cfg, pattern, v_max).tobytes()
    seeds = rng.normal(size=(3, 2, 3))
    assert seeded_candidates(g, v, seeds, cfg, 5.0).shape == (3, 3 + 2 * 18 + 2 * 9, 3)  # coarse ring at two speeds, 9 per seed


def test_the_forecasts_fixed_inputs_are_made_once_per_config_object():
    """``cached_by_identity``: the same config objects give the same result without a call; an equal config made
    apart is computed afresh, with an equal result."""
    from era.config import cached_by_identity
    from era.world.config import WorldConfig

    calls = []

    @cached_by_identity
    def terms(config, world):
        calls.append(1)
        return (config.horizon, world.dt)

    cfg, world = SearchConfig(), WorldConfig()
    assert terms(cfg, world) is terms(cfg, world) and len(calls) == 1
    assert terms(SearchConfig(), world) == terms(cfg, world) and len(calls) == 2
