"""Bootstrap intervals and paired verdicts (era.eval.stats): coverage on blocks with a known rate,
determinism, degenerate inputs, and the three verdicts on constructed cases."""

import numpy as np
import pytest

from era.errors import ConfigError, InputError, UnknownNameError
from era.eval.config import BenchConfig
from era.eval.metrics import EpisodeMetrics, block_row, compare_methods
from era.eval.stats import DOES_NOT_HOLD, HOLDS, INCONCLUSIVE, bootstrap_seed, paired_comparison, rate_interval, verdict


def synthetic_blocks(reps, n, rate, concentration, seed):
    """Blocks of ``n`` episodes whose pooled success rate is ``rate`` in expectation: each episode
    engages a random number of steps (some none) and has its own success probability ~ Beta."""
    rng = np.random.default_rng(seed)
    for _ in range(reps):
        engaged = rng.integers(0, 120, n)
        p = rng.beta(rate * concentration, (1 - rate) * concentration, n)
        yield rng.binomial(engaged, p), engaged


def test_pooled_rate_interval_covers_the_true_rate():
    # 300 blocks of 30 episodes, nominal 95 %: BCa over episodes covers about 0.92 here (bootstrap
    # intervals run a little narrow at 30 episodes, more so at 10)
    hits = []
    for r, (safe, engaged) in enumerate(synthetic_blocks(300, 30, 0.8, 20.0, seed=7)):
        lo, hi = rate_interval(safe, engaged, seed=r)
        hits.append(lo <= 0.8 <= hi)
    assert 0.90 <= np.mean(hits) <= 0.99


def test_per_flight_rate_interval_covers_the_true_rate():
    rng = np.random.default_rng(3)
    hits = []
    for r in range(300):
        reached = (rng.random(30) < 0.72).astype(float)
        interval = rate_interval(reached, np.ones(30), seed=r)
        if interval is not None:
            hits.append(interval[0] <= 0.72 <= interval[1])
    assert len(hits) == 300 and 0.90 <= np.mean(hits) <= 0.99


def test_paired_difference_interval_covers_the_true_difference():
    # the episodes share their difficulty (a per-episode base rate) and A is 0.1 better on each
    rng = np.random.default_rng(5)
    hits = []
    for r in range(200):
        eng_a, eng_b = rng.integers(1, 120, 30), rng.integers(1, 120, 30)
        base = 0.8 * rng.beta(4, 2, 30)
        c = paired_comparison((rng.binomial(eng_a, base + 0.1), eng_a), (rng.binomial(eng_b, base), eng_b), seed=r)
        hits.append(c.ci95[0] <= 0.1 <= c.ci95[1])
    assert 0.90 <= np.mean(hits) <= 0.99


def test_same_seed_same_interval_and_the_seed_matters():
    safe, engaged = next(synthetic_blocks(1, 10, 0.6, 5.0, seed=1))
    a = rate_interval(safe, engaged, seed=11)
    assert a == rate_interval(safe, engaged, seed=11)
    assert a != rate_interval(safe, engaged, seed=12)
    assert a[0] <= safe.sum() / engaged.sum() <= a[1]


def test_bootstrap_seeds_tell_long_labels_apart():
    assert bootstrap_seed(0, "era@ep0", "medium") != bootstrap_seed(0, "era@ep100", "medium")
    assert bootstrap_seed(0, "vpf", "medium") != bootstrap_seed(1, "vpf", "medium")
    assert bootstrap_seed(0, "vpf", "medium") == bootstrap_seed(0, "vpf", "medium")


@pytest.mark.parametrize("num, den", [
    ([3.0], [10.0]),  # one episode
    ([5.0, 5.0, 5.0], [10.0, 10.0, 10.0]),  # every episode alike
    ([1.0, 2.0, 4.0], [2.0, 4.0, 8.0]),  # different episodes, the same ratio in each
    ([0.0, 0.0], [0.0, 0.0]),  # nothing engaged
    ([0.0, 4.0, 0.0], [0.0, 9.0, 0.0]),  # one episode engaged
])
def test_degenerate_inputs_have_no_interval(num, den):
    assert rate_interval(np.array(num), np.array(den), seed=0) is None


def test_unengaged_episodes_add_nothing():
    safe, engaged = np.array([8.0, 3.0, 9.0, 5.0]), np.array([10.0, 6.0, 12.0, 9.0])
    with_idle = rate_interval(np.r_[safe, 0.0, 0.0], np.r_[engaged, 0.0, 0.0], seed=4)
    assert with_idle == rate_interval(safe, engaged, seed=4)
    assert rate_interval(safe, engaged, seed=4, resamples=0) is None


def test_bad_terms_are_refused():
    with pytest.raises(InputError, match="shape"):
        rate_interval(np.ones(3), np.ones(4), seed=0)
    with pytest.raises(InputError, match="finite"):
        rate_interval(np.array([1.0, np.nan]), np.ones(2), seed=0)
    with pytest.raises(InputError, match="resamples"):
        rate_interval(np.ones(3), np.ones(3), seed=0, resamples=-1)


def test_verdicts():
    assert verdict((0.01, 0.2), ">") == HOLDS and verdict((0.01, 0.2), "<") == DOES_NOT_HOLD
    assert verdict((-0.2, -0.01), ">") == DOES_NOT_HOLD and verdict((-0.2, -0.01), "<") == HOLDS
    assert verdict((-0.1, 0.1), ">") == INCONCLUSIVE and verdict((0.0, 0.1), ">") == INCONCLUSIVE
    assert verdict(None, "<") == INCONCLUSIVE
    with pytest.raises(InputError, match="claim"):
        verdict((0.1, 0.2), ">=")


def test_paired_comparison_holds_does_not_hold_and_is_inconclusive():
    rng = np.random.default_rng(0)
    engaged = rng.integers(40, 80, 12).astype(float)
    good = np.round(engaged * rng.uniform(0.75, 0.9, 12))
    bad = np.round(engaged * rng.uniform(0.4, 0.55, 12))
    better = paired_comparison((good, engaged), (bad, engaged), ">", seed=1)
    assert better.verdict == HOLDS and better.ci95[0] > 0 and better.difference == pytest.approx(
        good.sum() / engaged.sum() - bad.sum() / engaged.sum())
    assert paired_comparison((bad, engaged), (good, engaged), ">", seed=1).verdict == DOES_NOT_HOLD
    assert paired_comparison((bad, engaged), (good, engaged), "<", seed=1).verdict == HOLDS
    # the same method against itself with a little noise: the interval straddles 0
    noisy = np.clip(good + rng.integers(-3, 4, 12), 0, engaged)
    same = paired_comparison((good, engaged), (noisy, engaged), ">", seed=1)
    assert same.verdict == INCONCLUSIVE and same.ci95[0] < 0 < same.ci95[1]
    assert "holds" in better.describe("era", "vpf", "success_rate") and "era > vpf" in better.describe("era", "vpf")


def test_paired_comparison_degenerate_and_bad_inputs():
    ones = np.ones(5)
    # A reaches the goal in every episode, B in none: no resample changes the difference, which decides
    c = paired_comparison((ones, ones), (0 * ones, ones), ">", seed=0)
    assert c.difference == 1.0 and c.ci95 == (1.0, 1.0) and c.verdict == HOLDS
    nothing = paired_comparison((0 * ones, 0 * ones), (ones, ones), ">", seed=0)
    assert nothing.a is None and nothing.difference is None and nothing.verdict == INCONCLUSIVE
    with pytest.raises(InputError, match="same episodes"):
        paired_comparison((ones, ones), (ones[:4], ones[:4]), seed=0)


def episode(index, safe, warning, collision, reached=True, final_distance=0.5):
    return {"method": "?", "block": "medium", "index": index, **EpisodeMetrics(
        seed=index, steps=100, reached=reached, final_distance=final_distance,
        engaged_steps=safe + warning + collision, safe_steps=safe, warning_steps=warning, collision_steps=collision,
        min_clearance=1.0, reaction_time_ms=0.1, goal_projection_efficiency=None, excess_path_ratio=None,
        mean_jerk=None, mean_abs_curvature=None).to_dict()}


def test_compare_methods_pairs_results_episodes_by_index():
    rng = np.random.default_rng(2)
    eps = []
    for i in range(10):
        n = int(rng.integers(30, 60))
        eps.append({**episode(i, n - 3, 3, 0), "method": "era"})
        eps.append({**episode(i, n // 2, n - n // 2 - 2, 2), "method": "vpf"})
    rng.shuffle(eps)  # the order of the list does not matter, the indices do
    cfg = BenchConfig(seed=3)
    c = compare_methods(eps, "medium", "era", "vpf", "success_rate", ">", cfg)
    assert c.verdict == HOLDS and c.episodes == 10
    assert c == compare_methods(eps, "medium", "era", "vpf", "success_rate", ">", cfg)
    assert compare_methods(eps, "medium", "era", "vpf", "collision_rate", "<", cfg).verdict == HOLDS
    # every era flight is crash-free, no vpf flight is: no resample changes that
    assert compare_methods(eps, "medium", "era", "vpf", "crash_free_rate", ">", cfg).verdict == HOLDS
    with pytest.raises(UnknownNameError, match="pooled metric"):
        compare_methods(eps, "medium", "era", "vpf", "happiness", ">", cfg)
    with pytest.raises(InputError, match="same medium episodes"):
        compare_methods([e for e in eps if not (e["method"] == "vpf" and e["index"] == 4)], "medium", "era", "vpf")
    with pytest.raises(InputError, match="no extreme episodes"):
        compare_methods(eps, "extreme", "era", "vpf")


def test_rows_carry_seeded_intervals():
    rng = np.random.default_rng(9)
    eps = [EpisodeMetrics.from_dict(episode(i, int(rng.integers(10, 40)), int(rng.integers(0, 10)),
                                            int(rng.integers(0, 3)), reached=bool(i % 3)))
           for i in range(10)]
    row = block_row("era@ep0", "medium", eps)
    assert row == block_row("era@ep0", "medium", eps)
    assert row["success_rate_ci95"] != block_row("era@ep100", "medium", eps)["success_rate_ci95"]
    lo, hi = row["success_rate_ci95"]
    assert lo < row["success_rate"] < hi
    assert row["goal_reach_rate_ci95"] is not None and row["deadlock_rate_ci95"] is not None
    off = block_row("era@ep0", "medium", eps, bench=BenchConfig(bootstrap_resamples=0))
    assert all(off[f"{k}_ci95"] is None for k in ("success_rate", "goal_reach_rate", "crash_free_rate"))


def test_bench_config_validates_the_stats_fields():
    with pytest.raises(ConfigError, match="bootstrap_resamples"):
        BenchConfig(bootstrap_resamples=50)
    with pytest.raises(ConfigError, match="bootstrap_resamples"):
        BenchConfig(bootstrap_resamples=-1)
    with pytest.raises(ConfigError, match="deadlock_radius"):
        BenchConfig(deadlock_radius=0.0)


def test_a_difference_no_resample_changes_is_decided_by_its_sign():
    from era.eval.stats import paired_comparison

    reached_a, reached_b, one = np.ones(10), np.zeros(10), np.ones(10)
    assert paired_comparison((reached_a, one), (reached_b, one), ">", seed=0).verdict == "holds"
    assert paired_comparison((reached_b, one), (reached_a, one), ">", seed=0).verdict == "does not hold"
    assert paired_comparison((reached_a, one), (reached_a, one), ">", seed=0).verdict == "inconclusive"
