import numpy as np

from conftest import busy_observations
from era.artifacts import checkpoint
from era.controllers.era import ERAController
from era.retrieval.decide import decide


def test_ablation_switches_change_the_pipeline(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    obs = busy_observations()[-1]
    plain = decide(ckpt, ERAController(ckpt, cws=False).config, obs)
    assert (plain.cluster == -1).all()
    nofilter = decide(ckpt, ERAController(ckpt, stability_filter=False).config, obs)
    assert nofilter.accepted.all() and not nofilter.fallback.any()


def test_checkpoint_round_trip_gives_bit_identical_actions(tiny_checkpoint, tmp_path):
    path, ckpt, _ = tiny_checkpoint
    loaded = checkpoint.load(path)
    for obs in busy_observations(steps=10):
        a = decide(ckpt, ckpt.era, obs).command
        b = decide(loaded, loaded.era, obs).command
        np.testing.assert_array_equal(a, b)
    faiss = checkpoint.load(path, backend="faiss-flat")
    obs = busy_observations(steps=10)[-1]
    np.testing.assert_allclose(decide(faiss, faiss.era, obs).command, decide(ckpt, ckpt.era, obs).command, atol=1e-6)
