import numpy as np
import pytest

from era.retrieval.dynamics import LatentDynamics, clamp_spectrum, fit_dynamics, stability_mask, update_psi


def test_fit_recovers_a_contractive_model_and_clamps_an_expansive_one():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(8, 8)))
    psi_true = 0.8 * q
    gamma_true = rng.normal(size=(8, 3))
    z, a = rng.normal(size=(2000, 8)), rng.normal(size=(2000, 3))
    fit = fit_dynamics(z, a, z @ psi_true.T + a @ gamma_true.T, ridge=1e-8)
    np.testing.assert_allclose(fit.psi, psi_true, atol=1e-3)
    np.testing.assert_allclose(fit.gamma, gamma_true, atol=1e-3)
    grow = fit_dynamics(z, a, 1.3 * z + a @ gamma_true.T, ridge=1e-8)  # expansive truth
    assert np.linalg.svd(grow.psi, compute_uv=False).max() <= 0.99 + 1e-6
    assert np.abs(np.linalg.eigvals(grow.psi)).max() < 1.0
    upd = update_psi(grow, z, a, 1.5 * z + a @ gamma_true.T)
    assert np.linalg.svd(upd.psi, compute_uv=False).max() <= 0.99 + 1e-6
    np.testing.assert_array_equal(upd.gamma, grow.gamma)  # Γ fixed
    assert np.linalg.svd(clamp_spectrum(3 * np.eye(4)), compute_uv=False).max() == pytest.approx(0.99)


def test_filter_accepts_exactly_the_energy_decreasing_candidates():
    rng = np.random.default_rng(1)
    dyn = LatentDynamics(clamp_spectrum(rng.normal(size=(6, 6))), rng.normal(size=(6, 3)).astype(np.float32))
    z = rng.normal(size=(4, 6)).astype(np.float32)
    a = rng.normal(size=(4, 5, 3)).astype(np.float32)
    dv = dyn.energy_change(z, a)
    for b in range(4):
        for j in range(5):
            nxt = dyn.psi @ z[b] + dyn.gamma @ a[b, j]
            assert dv[b, j] == pytest.approx(nxt @ nxt - z[b] @ z[b], rel=1e-4, abs=1e-5)
    accepted, fallback = stability_mask(dv, np.ones_like(dv, bool))
    assert not fallback.any() or (accepted[fallback].sum(1) == 1).all()
    np.testing.assert_array_equal(accepted[~fallback], (dv < 0)[~fallback])


def test_fallback_keeps_the_nearest_when_everything_raises_energy():
    dv = np.array([[0.2, 0.1, 0.3], [-0.1, 0.5, -0.2]])
    accepted, fallback = stability_mask(dv, np.ones((2, 3), bool))
    assert fallback.tolist() == [True, False]
    assert accepted.tolist() == [[True, False, False], [True, False, True]]
