"""The seeded wide search: a coarse ring and perturbations of the retrieved commands, a quarter of the planner's."""

import numpy as np
import pytest

from era.errors import ConfigError
from era.forecast.config import SearchConfig
from era.forecast.search import SEED_YAWS_DEG, direction_pattern, search_candidates, seeded_candidates
from era.retrieval.config import VerifyConfig

GOAL, EGO = np.array([[20.0, 0.0, 0.0]]), np.array([[2.0, 0.0, 0.0]])


def test_the_seeds_and_their_turns_are_candidates_and_none_is_faster_than_allowed():
    seeds = np.array([[[3.0, 0.0, 0.0], [0.0, 6.0, 0.0]]])
    cmds = seeded_candidates(GOAL, EGO, seeds, SearchConfig(), 5.0)[0]
    full = search_candidates(GOAL, EGO, SearchConfig(), direction_pattern(SearchConfig()), 5.0)[0]
    assert len(cmds) < len(full) / 3
    assert np.linalg.norm(cmds, axis=1).max() <= 5.0 + 1e-9
    assert any(np.allclose(c, [3.0, 0.0, 0.0]) for c in cmds)  # the seed itself
    turned = 3.0 * np.array([np.cos(np.deg2rad(SEED_YAWS_DEG[-1])), np.sin(np.deg2rad(SEED_YAWS_DEG[-1])), 0.0])
    assert any(np.allclose(c, turned) for c in cmds)  # turned at its speed
    np.testing.assert_allclose(cmds[:3], full[:3])  # nominal, hold, brake first, as the full search's


def test_an_unknown_candidate_set_or_no_seed_is_refused():
    with pytest.raises(ConfigError, match="search_candidates"):
        VerifyConfig(search_candidates="some")
    with pytest.raises(ConfigError, match="seeds"):
        VerifyConfig(seeds=0)
