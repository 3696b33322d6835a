import numpy as np
import pytest

from era.errors import DataFormatError, InputError
from era.retrieval.bank import SOURCE_EXPERT, SOURCE_ONLINE, KnowledgeBank
from era.retrieval.selection import retrieval_weights


def random_bank(n=500, dim=16, backend="exact", seed=0):
    rng = np.random.default_rng(seed)
    bank = KnowledgeBank(dim, backend)
    bank.add(rng.normal(size=(n, dim)), rng.normal(size=(n, 3)), rng.normal(size=(n, dim)), SOURCE_EXPERT,
             np.arange(n) // 100, np.arange(n) % 100)
    return bank


def brute_force(bank, q, k):
    d = ((q[:, None, :].astype(np.float64) - bank.z[None].astype(np.float64)) ** 2).sum(-1)
    idx = np.argsort(d, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(d, idx, 1), idx


@pytest.mark.parametrize("backend", ["exact", "faiss-flat"])
def test_backends_equal_brute_force(backend):
    bank = random_bank(backend=backend)
    q = np.random.default_rng(1).normal(size=(7, 16)).astype(np.float32)
    d, i = bank.search(q, 5)
    d_ref, i_ref = brute_force(bank, q, 5)
    assert d.shape == (7, 5) and i.dtype == np.int64
    np.testing.assert_array_equal(i, i_ref)
    np.testing.assert_allclose(d, d_ref, rtol=1e-4, atol=1e-4)
    d1, i1 = bank.search(q[:1], 5)  # a single query is a batch of one
    np.testing.assert_array_equal(i1[0], i_ref[0])


def test_weights_sum_to_one_and_follow_reliability():
    d = np.array([[0.1, 0.1, 0.2]])
    w = retrieval_weights(d, np.array([[1.0, 1.0, 1.0]]), 0.1)
    np.testing.assert_allclose(w.sum(), 1.0)
    np.testing.assert_allclose(w[0, 0], w[0, 1])
    np.testing.assert_allclose(w[0, 0] / w[0, 2], np.exp(1.0))
    w2 = retrieval_weights(d, np.array([[0.5, 1.0, 1.0]]), 0.1)
    np.testing.assert_allclose(w2[0, 1] / w2[0, 0], 2.0)  # log ρ: half the reliability, half the weight
    w3 = retrieval_weights(np.array([[0.0, np.inf]]), np.ones((1, 2)), 0.1)
    np.testing.assert_allclose(w3, [[1.0, 0.0]])
    assert np.isfinite(retrieval_weights(np.array([[1e6, 2e6]]), np.ones((1, 2)), 1e-3)).all()


def test_reliability_updates_compound_and_floor():
    bank = random_bank(10)
    bank.downweight(np.array([3, 3, 5]), 0.5)
    np.testing.assert_allclose(bank.reliability[[3, 5, 0]], [0.25, 0.5, 1.0])
    bank.downweight(np.array([3]), 0.01, floor=0.01)
    assert bank.reliability[3] == pytest.approx(0.01)
    with pytest.raises(InputError, match="out of range"):
        bank.downweight(np.array([10]), 0.5)


def test_bad_queries():
    bank = random_bank(10)
    with pytest.raises(InputError, match=r"query: expected shape \[n, 16\]"):
        bank.search(np.zeros((1, 15)), 3)
    with pytest.raises(InputError, match="k: expected an integer in"):
        bank.search(np.zeros((1, 16)), 0)
    with pytest.raises(InputError, match="k: expected an integer in"):
        bank.search(np.zeros((1, 16)), 11)
    with pytest.raises(InputError, match="NaN"):
        bank.search(np.full((1, 16), np.nan), 3)
    with pytest.raises(InputError, match="empty"):
        KnowledgeBank(16).search(np.zeros((1, 16)), 1)


def test_round_trip_and_provenance(tmp_path):
    bank = random_bank(50)
    bank.add(np.ones((1, 16)), np.zeros((1, 3)), np.ones((1, 16)), SOURCE_ONLINE, 7, 9)
    bank.save(tmp_path / "bank.npz")
    back = KnowledgeBank.load(tmp_path / "bank.npz", "faiss-flat")
    np.testing.assert_array_equal(back.z, bank.z)
    assert back.provenance(50).source == "online-self" and back.provenance(50).episode == 7
    assert back.payload_bytes == 51 * (16 + 3 + 1) * 4
    with pytest.raises(DataFormatError, match="dimension"):
        KnowledgeBank.load(tmp_path / "bank.npz", dim=128)
