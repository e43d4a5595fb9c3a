"""The paired test of the mean difference (design §4.6, §7.5) against scipy on fixed data, and
where it appears: every comparison of results.json and table.md."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats as st

from robustgame.results import report, stats

ROBUST = np.array([3.1, 2.4, 5.0, 1.2, 0.7, 4.4, 2.2, 3.9, 1.8, 2.6, 0.9, 3.3])
BASE = np.array([3.5, 2.9, 4.1, 2.0, 1.4, 4.9, 2.0, 4.8, 2.1, 3.5, 1.1, 3.0])


@pytest.mark.parametrize("alternative", ["two-sided", "less", "greater"])
def test_the_t_p_value_is_scipys_paired_t_test(alternative):
    got = stats.paired_mean_test(ROBUST, BASE, alternative, n_resamples=2000)
    assert got["t_p"] == pytest.approx(st.ttest_rel(ROBUST, BASE, alternative=alternative).pvalue, rel=1e-12)
    assert got["mean_diff"] == pytest.approx(float(np.mean(ROBUST - BASE)), rel=1e-12)


@pytest.mark.parametrize("method", ["BCa", "percentile"])
def test_the_interval_is_scipys_paired_bootstrap_of_the_mean_difference(method):
    got = stats.paired_mean_test(ROBUST, BASE, n_resamples=5000, seed=7, method=method)
    ref = st.bootstrap((ROBUST, BASE), lambda x, y, axis=-1: np.mean(x - y, axis=axis), paired=True,
                       vectorized=True, n_resamples=5000, method=method, rng=np.random.default_rng(7))
    lo, hi = ref.confidence_interval
    assert got["mean_diff_ci95"] == pytest.approx([lo, hi], rel=1e-12)
    # and, as a check on the check, the percentile interval by hand: resampled pairs, not units
    if method == "percentile":
        rng = np.random.default_rng(0)
        d = ROBUST - BASE
        means = d[rng.integers(0, d.size, size=(20000, d.size))].mean(axis=1)
        assert got["mean_diff_ci95"] == pytest.approx(np.quantile(means, [0.025, 0.975]).tolist(), abs=0.05)


def test_degenerate_differences():
    x = np.arange(8.0)
    assert stats.paired_mean_test(x, x) == {"mean_diff": 0.0, "mean_diff_ci95": [0.0, 0.0], "t_p": 1.0}
    shifted = stats.paired_mean_test(x - 1.0, x)
    assert shifted["t_p"] == 0.0 and shifted["mean_diff_ci95"] == [-1.0, -1.0]
    assert stats.paired_mean_test(x - 1.0, x, "greater")["t_p"] == 1.0


def test_mean_and_rank_tests_can_disagree_and_the_comparison_keeps_both():
    """Most examples slightly lower, a few much higher: Wilcoxon says 'lower', the mean is higher."""
    robust = np.r_[np.full(30, 1.0), np.full(3, 30.0)]
    base = np.r_[np.full(30, 1.5), np.full(3, 2.0)] + np.linspace(0, 0.01, 33)
    schemes = {"r": {"c": stats.summarize(robust)}, "b": {"c": stats.summarize(base)}}
    comp = report.comparisons(schemes, roles={"r": "robust", "b": "baseline"}, n_resamples=2000)["r"]["b"]["c"]
    assert comp["wilcoxon_p"] == pytest.approx(st.wilcoxon(robust, base).pvalue)
    assert comp["t_p"] == pytest.approx(st.ttest_rel(robust, base).pvalue, rel=1e-12)
    assert comp["mean_diff"] > 0 and comp["wilcoxon_p"] < 0.05 and comp["t_p"] > comp["wilcoxon_p"]
    assert comp["test"] == stats.MEAN_TEST
    res = report.build_results({"name": "t"}, schemes, {}, {}, "two-sided", {"r": "robust", "b": "baseline"},
                               n_resamples=2000)
    table = report.format_table(res)
    assert "paired t-test of the mean difference" in table and f"t p = {comp['t_p']:.3f}" in table
