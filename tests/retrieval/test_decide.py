import numpy as np
import pytest

from conftest import busy_observations
from era.controllers.era import ERAController, coverage_teacher
from era.retrieval import checkpoint
from era.retrieval.decide import decide


def test_ablation_switches_change_the_pipeline(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    obs = busy_observations()[-1]
    teacher = coverage_teacher(ckpt.era)
    plain = decide(ckpt, ERAController(ckpt, cws=False).config, obs, teacher=teacher)
    assert (plain.cluster == -1).all()
    nofilter = decide(ckpt, ERAController(ckpt, stability_filter=False).config, obs, teacher=teacher)
    assert nofilter.accepted.all() and not nofilter.forced_nearest.any()


@pytest.mark.every_dispatch
def test_checkpoint_round_trip_gives_bit_identical_actions(tiny_checkpoint, tmp_path):
    path, ckpt, _ = tiny_checkpoint
    loaded = checkpoint.load(path)
    teacher = coverage_teacher(ckpt.era)
    for obs in busy_observations(steps=10):
        a = decide(ckpt, ckpt.era, obs, teacher=teacher).command
        b = decide(loaded, loaded.era, obs, teacher=teacher).command
        np.testing.assert_array_equal(a, b)
    faiss = checkpoint.load(path, backend="faiss-flat")
    obs = busy_observations(steps=10)[-1]
    np.testing.assert_allclose(decide(faiss, faiss.era, obs, teacher=teacher).command,
                               decide(ckpt, ckpt.era, obs, teacher=teacher).command, atol=1e-6)
