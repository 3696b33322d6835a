"""``ReproduceConfig`` refuses a profile whose stages fly different worlds, and the named profiles pass."""

from dataclasses import replace

import pytest

from era.errors import ConfigError
from era.reproduce.config import REPRODUCE_PROFILES, reproduce_profile
from era.retrieval.config import ERAConfig


@pytest.mark.parametrize("name", REPRODUCE_PROFILES)
def test_the_named_profiles_fly_one_world(name):
    assert reproduce_profile(name).profile == name


@pytest.mark.parametrize("name", REPRODUCE_PROFILES)
def test_every_profile_reproduces_the_papers_era_not_our_extensions(name):
    era = reproduce_profile(name).pretrain.era  # ERA-0's settings, which every ERA row inherits
    assert era.confidence_fallback is False and era.reliability_floor == 0.0
    assert era == ERAConfig.paper() and ERAConfig().confidence_fallback  # the library's default keeps them


def test_a_stage_in_another_world_is_refused_with_its_field_path():
    tiny = reproduce_profile("tiny")
    faster = replace(tiny.bench.world, v_max=6.0)
    with pytest.raises(ConfigError, match=r"'bench\.world\.v_max' = 6\.0.*dataset\.world\.v_max = 5\.0"):
        replace(tiny, bench=replace(tiny.bench, world=faster))
    wider = replace(tiny.refine.events, sensing_radius=7.0)
    with pytest.raises(ConfigError, match=r"refine\.events\.sensing_radius"):
        replace(tiny, refine=replace(tiny.refine, events=wider))
    ab = tiny.ablation  # a nested stage two levels down is checked too
    with pytest.raises(ConfigError, match=r"ablation\.bench\.world\.goal_radius"):
        replace(tiny, ablation=replace(ab, bench=replace(ab.bench, world=replace(ab.bench.world, goal_radius=3.0))))


def test_the_whole_world_may_change_when_every_stage_changes_with_it():
    tiny = reproduce_profile("tiny")
    w = replace(tiny.dataset.world, v_max=6.0)
    ab = tiny.ablation
    cfg = replace(tiny, dataset=replace(tiny.dataset, world=w), pretrain=replace(tiny.pretrain, world=w),
                  refine=replace(tiny.refine, world=w), bench=replace(tiny.bench, world=w),
                  powered=replace(tiny.powered, world=w),
                  ablation=replace(ab, refine=replace(ab.refine, world=w), dataset=replace(ab.dataset, world=w),
                                   paper_dataset=replace(tiny.dataset, world=w), bench=replace(ab.bench, world=w)))
    assert cfg.bench.world.v_max == 6.0
