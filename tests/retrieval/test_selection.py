import numpy as np

from era.retrieval.selection import cluster_actions, fuse

LEFT, RIGHT = np.array([0.0, 2.0, 0.0]), np.array([0.0, -2.0, 0.0])


def fork():
    """A symmetric fork: strong dodges left and right with similar weight, plus weaker ones."""
    actions = np.array([[LEFT, RIGHT, LEFT * 0.9 + [0.1, 0, 0], RIGHT * 0.95, [0.0, 0.1, 1.5]]])
    weights = np.array([[0.26, 0.25, 0.2, 0.2, 0.09]])
    return actions, weights, np.ones((1, 5), bool)


def test_cws_picks_one_side_of_a_symmetric_fork():
    actions, weights, accepted = fork()
    fused, cluster, chosen = fuse(actions, weights, accepted, use_cws=True)
    assert cluster[0, 0] == cluster[0, 2] != cluster[0, 1] == cluster[0, 3] != cluster[0, 4]
    assert fused[0, 1] > 1.5  # a left dodge, not the near-zero average
    np.testing.assert_allclose(fused[0], (0.26 * LEFT + 0.2 * (LEFT * 0.9 + [0.1, 0, 0])) / 0.46)
    assert chosen[0] == cluster[0, 0]


def test_without_cws_the_fork_averages_to_almost_straight():
    actions, weights, accepted = fork()
    fused, cluster, chosen = fuse(actions, weights, accepted, use_cws=False)
    np.testing.assert_allclose(fused[0], (weights[0, :, None] * actions[0]).sum(0) / weights.sum())
    assert abs(fused[0, 1]) < 0.2 and (cluster == -1).all() and chosen[0] == -1


def test_rejected_candidates_never_join_and_zero_actions_cluster_together():
    actions = np.array([[LEFT, np.zeros(3), np.zeros(3), RIGHT]])
    weights = np.array([[0.1, 0.3, 0.3, 0.3]])
    accepted = np.array([[True, True, True, False]])
    cluster = cluster_actions(actions, weights, accepted)
    assert cluster[0, 3] == -1 and cluster[0, 1] == cluster[0, 2] != cluster[0, 0]
    fused, _, _ = fuse(actions, weights, accepted)
    np.testing.assert_allclose(fused, 0.0)  # the zero-action cluster weighs more


def test_batched_rows_are_independent():
    a1, w1, m1 = fork()
    batch = np.concatenate([a1, a1[:, ::-1]]), np.concatenate([w1, w1[:, ::-1]]), np.ones((2, 5), bool)
    fused, _, _ = fuse(*batch)
    np.testing.assert_allclose(fused[0], fused[1])


def test_single_decisions_and_batches_fuse_alike():
    """A batch fuses row by row: each row alone must give what it gives inside the batch."""
    rng = np.random.default_rng(3)
    B, k = 64, 5
    actions = rng.normal(size=(B, k, 3)) * rng.choice([0.0, 1.0], size=(B, k, 1), p=[0.1, 0.9])
    actions[:8, 1] = actions[:8, 0] * 0.5  # same direction: must share a cluster
    weights = rng.dirichlet(np.ones(k), size=B)
    accepted = rng.random((B, k)) < 0.7
    accepted[:, 0] |= ~accepted.any(axis=1)
    for cws in (True, False):
        batch = fuse(actions, weights, accepted, cws)
        rows = [fuse(actions[b : b + 1], weights[b : b + 1], accepted[b : b + 1], cws) for b in range(B)]
        np.testing.assert_allclose(np.concatenate([r[0] for r in rows]), batch[0], atol=1e-12)
        np.testing.assert_array_equal(np.concatenate([r[1] for r in rows]), batch[1])
        np.testing.assert_array_equal(np.concatenate([r[2] for r in rows]), batch[2])


def test_a_row_without_accepted_candidates_is_refused():
    import pytest

    from era.errors import InputError

    actions, weights, accepted = fork()
    with pytest.raises(InputError, match="accepted"):
        fuse(actions, weights, np.zeros_like(accepted))
