"""The curriculum schedule shared by refinement and PPO (era.train.curriculum)."""

import numpy as np
import pytest

from era.train.curriculum import difficulty, profile_for
from era.train.refine.config import RefineConfig


def test_curriculum_schedule_and_profiles():
    cfg = RefineConfig()
    d = [difficulty(cfg, s, 0.0) for s in (0, 15000, 30000, 45000, 60000, 120000)]
    assert d == sorted(d) and d[0] == pytest.approx(0.05 + 0.85 / (1 + np.exp(5)))
    assert d[2] == pytest.approx(0.05 + 0.85 * 0.5)
    assert difficulty(cfg, 30000, 1.0) == pytest.approx(min(1.0, d[2] + 0.2))
    assert difficulty(cfg, 10**7, 1.0) == 1.0
    assert [profile_for(cfg, x) for x in (0.0, 0.3, 0.6, 0.8, 1.0)] == ["easy", "medium", "hard", "extreme", "extreme"]


def test_ppo_follows_the_refinement_schedule_over_its_own_budget():
    """PPO's schedule is refinement's with the ramp over half its budget: same curve, rescaled steps."""
    refine, ppo = RefineConfig(), RefineConfig(ramp_steps=1000)
    for frac in (0.0, 0.25, 0.5, 1.0, 2.0):
        assert difficulty(ppo, int(frac * 1000), 0.3) == pytest.approx(difficulty(refine, int(frac * 60000), 0.3))
