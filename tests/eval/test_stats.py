import math

import numpy as np
import pytest

from mobman.eval.stats import bootstrap_mean_interval, mean_summary, paired_difference, rate_summary, wilson_interval


def test_wilson_matches_published_values():
    # Wilson (1927) / Newcombe (1998) table: 95% intervals
    low, high = wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)
    low, high = wilson_interval(5, 10)
    assert (low, high) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    low, high = wilson_interval(81, 263)
    assert (low, high) == pytest.approx((0.2553, 0.3662), abs=1e-4)


def test_wilson_refuses_impossible_counts():
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(11, 10)
    with pytest.raises(ValueError, match="confidence"):
        wilson_interval(1, 10, confidence=1.5)


def test_bootstrap_interval_covers_mean_and_narrows_with_more_samples():
    rng = np.random.default_rng(3)
    small, large = rng.normal(2.0, 1.0, 30), rng.normal(2.0, 1.0, 3000)
    low_s, high_s = bootstrap_mean_interval(small)
    low_l, high_l = bootstrap_mean_interval(large)
    assert low_s < small.mean() < high_s
    assert low_l < 2.0 < high_l
    assert high_l - low_l < 0.3 * (high_s - low_s)


def test_mean_summary_counts_missing_and_infinite_values_apart():
    entry = mean_summary(np.array([1.0, 3.0, np.nan, np.inf]))
    assert entry["mean"] == 2.0 and entry["n"] == 2
    assert entry["n_missing"] == 1 and entry["n_infinite"] == 1


def test_rate_summary_reports_share_and_counts():
    entry = rate_summary(np.array([1, 0, 1, 1]))
    assert entry["value"] == 0.75 and entry["successes"] == 3 and entry["n"] == 4
    assert entry["ci_low"] < 0.75 < entry["ci_high"]


def test_paired_difference_uses_only_pairs_where_both_are_defined():
    values = np.array([2.0, 3.0, np.nan, 5.0])
    reference = np.array([1.0, 1.0, 1.0, np.nan])
    entry = paired_difference(values, reference)
    assert entry["n_pairs"] == 2 and entry["mean_difference"] == 1.5
    same = paired_difference(np.arange(5.0), np.arange(5.0))
    assert same["mean_difference"] == 0.0 and same["ci_low"] == same["ci_high"] == 0.0
    with pytest.raises(ValueError, match="aligned"):
        paired_difference(np.zeros(3), np.zeros(4))
    assert math.isnan(paired_difference(np.array([np.nan]), np.array([1.0]))["mean_difference"])


def test_metrics_resampled_together_get_the_intervals_each_gets_alone(monkeypatch):
    import mobman.eval.stats as stats

    rng = np.random.default_rng(5)
    columns = {
        "wide": rng.normal(0.0, 3.0, 400),
        "narrow": rng.normal(1.0, 0.1, 400),
        "constant": np.full(400, 2.5),
        "gappy": np.where(rng.random(400) < 0.2, np.nan, rng.exponential(1.0, 400)),
        "singular": np.where(rng.random(400) < 0.1, np.inf, rng.normal(size=400)),
    }
    together = stats.mean_summaries(columns)
    assert list(together) == list(columns)
    for name, values in columns.items():
        alone = mean_summary(values)
        assert together[name].keys() == alone.keys()
        for key, value in alone.items():
            assert together[name][key] == (value if isinstance(value, str) else pytest.approx(value, rel=1e-12)), key
    assert together["constant"]["ci_low"] == together["constant"]["ci_high"] == 2.5
    # the same draws whether their counts are kept or drawn block by block (more episodes than the cache takes)
    kept = stats.bootstrap_mean_intervals(np.column_stack([columns["wide"], columns["narrow"]]))
    monkeypatch.setattr(stats, "_KEPT_COUNTS", 0)
    drawn = stats.bootstrap_mean_intervals(np.column_stack([columns["wide"], columns["narrow"]]))
    np.testing.assert_allclose(drawn, kept, rtol=1e-12)
    # and a resample's mean is the mean of the episodes it drew
    index = np.random.default_rng(stats.BOOTSTRAP_SEED).integers(0, 400, size=(1, 400))
    counts = next(iter(stats._drawn_blocks(400, 1, stats.BOOTSTRAP_SEED)))[1]
    assert counts @ columns["wide"] / 400 == pytest.approx(columns["wide"][index[0]].mean(), rel=1e-12)


def test_paired_differences_resampled_together_equal_each_alone():
    from mobman.eval.stats import paired_differences

    rng = np.random.default_rng(6)
    a, b = rng.normal(size=(2, 300)), rng.normal(size=(2, 300))
    a[1, :20] = np.nan
    together = paired_differences({"x": (a[0], b[0]), "y": (a[1], b[1])})
    for name, row in (("x", 0), ("y", 1)):
        alone = paired_difference(a[row], b[row])
        for key, value in alone.items():
            assert together[name][key] == (value if isinstance(value, str) else pytest.approx(value, rel=1e-12))
    assert together["y"]["n_pairs"] == 280
    with pytest.raises(ValueError, match="aligned"):
        paired_differences({"x": (np.zeros(3), np.zeros(4))})
