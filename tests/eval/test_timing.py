"""The timer behind ``era latency`` and ``era scale``: warm-up calls untimed, then one interval per call."""

import numpy as np

from era.eval.perf.timing import call_times, summary_ms, timings


def test_call_times_warms_up_then_times_every_call_in_order():
    calls = []
    t = call_times(calls.append, 3, warmup=2, warm=lambda i: calls.append(f"warm{i}"))
    assert calls == ["warm0", "warm1", 0, 1, 2]
    assert t.shape == (3,) and (t >= 0).all()


def test_summary_is_mean_and_percentiles_in_ms():
    s = summary_ms(np.array([0.001, 0.002, 0.003]))
    assert list(s) == ["mean_ms", "p50_ms", "p95_ms", "p99_ms"]
    assert np.isclose(s["mean_ms"], 2.0) and np.isclose(s["p50_ms"], 2.0) and s["p99_ms"] <= 3.0
    assert set(timings(lambda: None, 1, 5)) == set(s)
