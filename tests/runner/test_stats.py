"""The runner's statistics against independent computations (closed forms, enumeration)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from robustgame.errors import InvalidInputError, ShapeError
from robustgame.results import stats


def test_t_interval_matches_the_formula_with_a_tabulated_quantile():
    x = [1.0, 2.0, 4.0, 7.0, 11.0]
    # t_{0.975, 4} = 2.776445105 (statistical tables); s = sample std with n - 1
    mean = sum(x) / 5
    s = math.sqrt(sum((v - mean) ** 2 for v in x) / 4)
    half = 2.776445105 * s / math.sqrt(5)
    lo, hi = stats.t_interval(x)
    assert lo == pytest.approx(mean - half, abs=1e-8)
    assert hi == pytest.approx(mean + half, abs=1e-8)


def test_t_interval_of_one_sample_is_the_point():
    assert stats.t_interval([3.5]) == (3.5, 3.5)


def test_bootstrap_interval_agrees_with_t_interval_on_normal_data():
    rng = np.random.default_rng(1)
    x = rng.normal(5.0, 2.0, size=400)
    lo_t, hi_t = stats.t_interval(x)
    lo_b, hi_b = stats.bootstrap_interval(x, n_resamples=4000, seed=0)
    assert lo_b < x.mean() < hi_b
    assert (hi_b - lo_b) == pytest.approx(hi_t - lo_t, rel=0.1)
    assert stats.bootstrap_interval(x, n_resamples=500, seed=3) == stats.bootstrap_interval(x, n_resamples=500, seed=3)


def _exact_wilcoxon_two_sided(d):
    """p-value by enumerating all 2^n sign assignments of the ranks (no ties, no zeros)."""
    d = np.asarray(d, dtype=float)
    ranks = np.argsort(np.argsort(np.abs(d))) + 1
    w_plus = ranks[d > 0].sum()
    total = ranks.sum()
    stat = min(w_plus, total - w_plus)
    count = 0
    n_all = 0
    for signs in itertools.product([0, 1], repeat=len(d)):
        wp = sum(r for r, s in zip(ranks, signs) if s)
        n_all += 1
        if min(wp, total - wp) <= stat:
            count += 1
    return count / n_all


def test_wilcoxon_matches_exact_enumeration():
    robust = np.array([1.0, 2.1, 0.5, 3.3, 1.2, 0.9, 2.8, 0.4, 1.7])
    base = np.array([1.6, 2.0, 1.9, 4.0, 2.5, 1.25, 3.1, 1.5, 1.2])
    d = robust - base
    assert len(set(np.abs(d).round(12))) == len(d) and np.all(d != 0)
    assert stats.wilcoxon_p(robust, base) == pytest.approx(_exact_wilcoxon_two_sided(d), rel=1e-9)


def test_wilcoxon_hand_computed_case():
    # d = [-1, -2, -3, -4, +5]: ranks 1..5, W+ = 5, W- = 10, min = 5. Of the 32 sign patterns,
    # those with min(W+, 15 - W+) <= 5 are W+ in {0..5} or {10..15}: 1+1+1+2+2+3 = 10 each side.
    robust = np.array([0.0, 0.0, 0.0, 0.0, 5.0])
    base = np.array([1.0, 2.0, 3.0, 4.0, 0.0])
    assert stats.wilcoxon_p(robust, base) == pytest.approx(20 / 32)


def test_wilcoxon_one_sided_and_degenerate_cases():
    r = np.arange(1.0, 21.0)
    b = r + 1.0 + 0.01 * np.arange(20)  # robust always lower
    assert stats.wilcoxon_p(r, b, alternative="less") < 1e-4
    assert stats.wilcoxon_p(r, b, alternative="greater") > 0.99
    assert stats.wilcoxon_p(r, r.copy()) == 1.0
    with pytest.raises(ShapeError, match="equal lengths"):
        stats.wilcoxon_p([1.0, 2.0], [1.0])


def test_improvement_and_summary():
    assert stats.improvement_pct(50.0, 100.0) == pytest.approx(50.0)
    assert stats.improvement_pct(150.0, 100.0) == pytest.approx(-50.0)
    s = stats.summarize([1.0, 2.0, 3.0])
    assert set(s) == {"mean", "ci95", "per_sample"}
    assert s["mean"] == 2.0 and s["per_sample"] == [1.0, 2.0, 3.0] and s["ci95"][0] < 2.0 < s["ci95"][1]
    with pytest.raises(InvalidInputError, match="non-finite"):
        stats.summarize([1.0, float("nan")])


# -- against scipy, and in a finished run --------------------------------------------------------
def _scipy_bootstrap(x, n_resamples, seed, level=0.95):
    import inspect

    from scipy.stats import bootstrap

    seeded = "rng" if "rng" in inspect.signature(bootstrap).parameters else "random_state"
    res = bootstrap((np.asarray(x),), np.mean, n_resamples=n_resamples, confidence_level=level,
                    method="percentile", vectorized=True, **{seeded: np.random.default_rng(seed)})
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


@pytest.mark.parametrize("n", [2, 7, 150])
def test_t_interval_is_scipys(n):
    from scipy.stats import sem, t

    x = np.random.default_rng(n).gamma(2.0, size=n)
    for level in (0.9, 0.95):
        want = t.interval(level, n - 1, loc=x.mean(), scale=sem(x))
        assert stats.t_interval(x, level) == pytest.approx(want, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize(("n", "resamples"), [(37, 1000), (400, 6000)])  # 400 x 6000 is drawn in chunks
def test_bootstrap_interval_is_scipys_percentile_bootstrap(n, resamples):
    x = np.random.default_rng(n).lognormal(size=n)
    got = stats.bootstrap_interval(x, n_resamples=resamples, seed=11)
    assert got == pytest.approx(_scipy_bootstrap(x, resamples, 11), rel=1e-12, abs=1e-12)
    assert got != pytest.approx(_scipy_bootstrap(x, resamples, 12), rel=1e-9)  # the seed matters


@pytest.fixture(scope="module")
def one_sided(tmp_path_factory, tiny):
    """A tiny run with a one-sided test and bootstrap intervals."""
    from robustgame.runner import run_experiment

    cfg = tiny("schemes.run=[original, random, robust]", "evaluation.conditions=[original, ood]",
               "evaluation.alternative=less", "evaluation.ci=bootstrap", "evaluation.bootstrap_samples=2000",
               "equilibrium.enabled=false")
    return run_experiment(cfg, tmp_path_factory.mktemp("one_sided") / "run", progress=False)


def test_a_run_reports_scipys_bootstrap_intervals(one_sided):
    seed, n = one_sided["config"]["seed"], one_sided["config"]["evaluation"]["bootstrap_samples"]
    for scheme, conds in one_sided["schemes"].items():
        for cond, entry in conds.items():
            want = _scipy_bootstrap(entry["per_sample"], n, seed)
            assert entry["ci95"] == pytest.approx(want, rel=1e-12, abs=1e-12), (scheme, cond)


def test_a_one_sided_run_tests_whether_robusts_costs_are_lower(one_sided):
    """``alternative: less`` means robust < baseline: Wilcoxon on (robust, baseline), in that order."""
    from scipy.stats import wilcoxon

    s = one_sided["schemes"]
    for base, row in one_sided["wilcoxon_p"].items():
        for cond, p in row.items():
            r, b = np.asarray(s["robust"][cond]["per_sample"]), np.asarray(s[base][cond]["per_sample"])
            right = wilcoxon(r, b, alternative="less").pvalue
            swapped = wilcoxon(b, r, alternative="less").pvalue
            assert abs(right - swapped) > 1e-3, "this run cannot tell the argument order apart"
            assert p == pytest.approx(right, rel=1e-9), f"robust vs {base} on {cond}: p = {p}, want {right}"
            # and with the direction of the effect: p < 1/2 exactly when the signed-rank sum of the
            # positive differences r − b lies below its null mean n(n + 1)/4 (robust mostly lower)
            d = (r - b)[r != b]
            w_plus = (np.argsort(np.argsort(np.abs(d))) + 1)[d > 0].sum()
            assert w_plus != len(d) * (len(d) + 1) / 4
            assert (p < 0.5) == (w_plus < len(d) * (len(d) + 1) / 4)


@pytest.mark.parametrize("alternative", ["two-sided", "less", "greater"])
def test_the_stratified_test_of_one_stratum_is_scipys_normal_approximation(alternative):
    from scipy import stats as st

    g = np.random.default_rng(3)
    r = g.normal(0.0, 1.0, 400)
    b = r + g.normal(0.15, 1.0, 400)
    b[:25] = r[:25]  # zero differences: dropped
    b[25:60] = r[25:60] + 0.5  # tied |differences|
    got = stats.stratified_wilcoxon_p([(r, b)], alternative)
    ref = st.wilcoxon(r, b, zero_method="wilcox", correction=False, method="approx", alternative=alternative)
    assert got["p"] == pytest.approx(ref.pvalue, rel=1e-12)
    assert got["n"] == 375 and got["z"] < 0  # robust (r) lower


def test_k_copies_of_a_stratum_multiply_its_statistic_by_the_root_of_k():
    # T and its null variance both add up over strata, so k identical strata give sqrt(k) z
    g = np.random.default_rng(4)
    r, b = g.exponential(1.0, 200), g.exponential(1.1, 200)
    one = stats.stratified_wilcoxon_p([(r, b)])
    four = stats.stratified_wilcoxon_p([(r, b)] * 4)
    assert four["z"] == pytest.approx(2.0 * one["z"], rel=1e-12)
    assert four["n"] == 4 * one["n"]
    # strata are ranked separately: shifting one stratum's costs by a constant changes nothing
    shifted = stats.stratified_wilcoxon_p([(r, b), (r + 100.0, b + 100.0)])
    assert shifted["z"] == pytest.approx(stats.stratified_wilcoxon_p([(r, b)] * 2)["z"], rel=1e-9)


def test_the_stratified_test_of_identical_costs_and_bad_input():
    x = np.arange(10.0)
    assert stats.stratified_wilcoxon_p([(x, x), (x, x)]) == {"p": 1.0, "z": 0.0, "n": 0}
    with pytest.raises(ShapeError):
        stats.stratified_wilcoxon_p([(x, x[:5])])
    with pytest.raises(InvalidInputError, match="alternative"):
        stats.stratified_wilcoxon_p([(x, x + 1)], "bigger")
