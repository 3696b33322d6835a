import numpy as np


def test_pretraining_is_reproducible(tiny_dataset):
    from conftest import TINY_PRETRAIN
    from era.retrieval.config import PretrainConfig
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


def test_a_condensed_bank_keeps_one_entry_per_run_of_k_steps_while_the_dynamics_learn_from_every_pair(tiny_dataset):
    from conftest import TINY_PRETRAIN
    from era.retrieval.condense import runs
    from era.retrieval.config import PretrainConfig
    from era.train.pretrain import build_checkpoint

    full, _ = build_checkpoint(tiny_dataset, PretrainConfig(**TINY_PRETRAIN), progress=False)
    thin, r = build_checkpoint(tiny_dataset, PretrainConfig(**TINY_PRETRAIN, bank_every=3), progress=False)
    engaged = np.nonzero(tiny_dataset.counts > 0)[0]
    first, span = runs(full.bank.source, tiny_dataset.episode[engaged], tiny_dataset.step[engaged], full.bank.z, 3)
    kept = engaged[first]
    np.testing.assert_array_equal(thin.bank.span, span)
    assert len(thin.bank) == len(kept) == r.report["bank_size"] < len(full.bank) and r.report["bank_every"] == 3
    np.testing.assert_array_equal(thin.bank.step, tiny_dataset.step[kept])
    np.testing.assert_array_equal(thin.dynamics.psi, full.dynamics.psi)  # from every pair, as before
    assert thin.tau == full.tau and thin.calibration.bank_size == len(thin.bank)
    # every kept entry still shows its stored scene, and it is the entry's own
    assert len(thin.scenes) == len(thin.bank)
    np.testing.assert_array_equal(thin.bank.z, full.bank.z[np.searchsorted(engaged, kept)])
