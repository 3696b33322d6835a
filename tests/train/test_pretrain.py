import numpy as np


def test_pretraining_is_reproducible(tiny_dataset):
    from conftest import TINY_PRETRAIN
    from era.train.config import PretrainConfig
    from era.train.pretrain import build_checkpoint

    a, ra = build_checkpoint(tiny_dataset, PretrainConfig(**TINY_PRETRAIN), progress=False)
    b, rb = build_checkpoint(tiny_dataset, PretrainConfig(**TINY_PRETRAIN), progress=False)
    for name, arr in a.encoder.as_dict().items():
        np.testing.assert_array_equal(arr, getattr(b.encoder, name))
    np.testing.assert_array_equal(a.bank.z_next, b.bank.z_next)
    assert ra.history == rb.history
    assert ra.history[-1]["train_loss"] < ra.history[0]["train_loss"]
    r = ra.report
    assert r["bank_size"] == int((tiny_dataset.counts > 0).sum()) and r["psi_max_singular_value"] <= 0.99 + 1e-6
    assert -1 <= r["heldout_latent_dphys_pearson"] <= 1
    # the confidence calibration is made with the bank, seeded
    np.testing.assert_array_equal(a.calibration.nn_distances, b.calibration.nn_distances)
    assert a.calibration.threshold == b.calibration.threshold == r["confidence_calibration"]["threshold"]
    assert a.calibration.bank_size == len(a.bank)
