import numpy as np
import pytest

from era.errors import InputError
from era.retrieval.encoder import EncoderParams, encode, encode_arrays, predict_action
from era.world.events import from_lists

pytestmark = pytest.mark.every_dispatch  # run again under another CPU's dispatch (tests/test_portability.py)


def test_permutation_invariance_and_padding(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    p = ckpt.encoder
    rng = np.random.default_rng(0)
    ev = rng.normal(size=(4, 13))
    ev[:, 0] = [0, 1, 2, 0]
    gd = np.array([[10.0, 2, 0]])
    z = encode(p, from_lists([ev], np.zeros((1, 3)), gd))
    z_perm = encode(p, from_lists([ev[[2, 0, 3, 1]]], np.zeros((1, 3)), gd))
    np.testing.assert_allclose(z, z_perm, rtol=1e-5, atol=1e-6)
    # the same list padded with more empty slots, inside a batch with a longer list
    batch = from_lists([ev, np.concatenate([ev, ev[:2]])], np.zeros((2, 3)), np.repeat(gd, 2, 0))
    np.testing.assert_allclose(encode(p, batch)[0], z[0], rtol=1e-5, atol=1e-6)
    assert z.dtype == np.float32 and z.shape == (1, 16)


def test_large_batches_encode_like_single_lists(tiny_checkpoint):
    """Batches skip the padding; each row must match its own encoding."""
    _, ckpt, _ = tiny_checkpoint
    rng = np.random.default_rng(1)
    B, K = 16, 7
    events = rng.normal(size=(B, K, 13))
    mask = rng.random((B, K)) < 0.5
    mask[3] = False  # an empty list inside the batch
    z = encode_arrays(ckpt.encoder, events, mask)
    rows = np.concatenate([encode_arrays(ckpt.encoder, events[b : b + 1], mask[b : b + 1]) for b in range(B)])
    np.testing.assert_allclose(z, rows, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(z[3], 0.0)


def test_empty_list_encodes_to_zero(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    z = encode_arrays(ckpt.encoder, np.zeros((3, 2, 13)), np.zeros((3, 2), bool))
    np.testing.assert_array_equal(z, 0.0)
    assert encode_arrays(ckpt.encoder, np.zeros((2, 0, 13)), np.zeros((2, 0), bool)).shape == (2, 16)


def test_numpy_forward_matches_the_trained_torch_model(tiny_dataset):
    import torch

    from era.retrieval.config import PretrainConfig
    from era.train.pretrain import _model, export

    torch.manual_seed(0)
    model = _model(PretrainConfig(hidden=32, latent_dim=16), np.zeros(13), np.ones(13))
    obs = tiny_dataset.observations(np.arange(50))
    with torch.no_grad():
        zt = model(torch.as_tensor(obs.events, dtype=torch.float32), torch.as_tensor(obs.mask, dtype=torch.float32))
        at = model.head(zt)
    p = export(model)
    np.testing.assert_allclose(encode(p, obs), zt.numpy(), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(predict_action(p, encode(p, obs)), at.numpy(), rtol=1e-4, atol=1e-5)


def test_bad_weights_are_refused(tiny_checkpoint):
    _, ckpt, _ = tiny_checkpoint
    d = ckpt.encoder.as_dict()
    with pytest.raises(InputError, match="missing"):
        EncoderParams.from_dict({k: v for k, v in d.items() if k != "rho_w2"})
    with pytest.raises(InputError, match="phi_w1 has shape"):
        EncoderParams.from_dict({**d, "phi_w1": np.zeros((12, 32))})
    with pytest.raises(InputError, match="NaN"):
        EncoderParams.from_dict({**d, "head_b2": np.array([np.nan, 0, 0])})
