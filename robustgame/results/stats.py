"""Statistics of per-sample costs: confidence intervals, paired tests of the mean difference and
paired Wilcoxon tests, improvements.

Every function takes plain sequences or arrays of per-sample costs (one number per test
example, as :mod:`robustgame.keys` defines them) and returns Python floats, so the results go
straight into ``results.json``.
"""

from __future__ import annotations

import math
import warnings
from typing import Sequence

import numpy as np
from scipy import stats as _st

from robustgame.errors import InvalidInputError, ShapeError, TooFewSamplesWarning

__all__ = ["mean_ci", "t_interval", "bootstrap_interval", "bca_interval", "wilcoxon_p", "stratified_wilcoxon_p",
           "improvement_pct", "improvement_interval", "paired_mean_test", "summarize", "MIN_SAMPLES",
           "TooFewSamplesWarning", "MEAN_TEST", "CI_METHODS"]

#: The interval methods of :func:`mean_ci` (the values ``evaluation.ci`` accepts).
CI_METHODS = ("t", "bootstrap", "bca")

#: The ``scipy.stats.bootstrap`` methods the paired intervals accept.
_PAIRED_METHODS = ("BCa", "percentile", "basic")

#: Bound on the numbers in one batch of a bootstrap's resample matrix (memory, not results).
_BATCH_NUMBERS = 2_000_000

#: What a verdict about mean cost rests on (design §4.6, §7.5): the paired t-test of the mean
#: difference, with the paired bootstrap interval of that difference beside it.
MEAN_TEST = "paired t-test of the mean difference"

#: Below this many samples (or pairs) the statistics warn: it is the smallest n at which the
#: exact two-sided Wilcoxon test can reach p < 0.05 (its floor is 2/2ⁿ), and with n = 1 an
#: interval has zero width and the test has nothing to rank.
MIN_SAMPLES = 6


def _warn_few(n: int, what: str) -> None:
    if n >= MIN_SAMPLES:
        return
    if what == "interval":
        msg = (f"a confidence interval from {n} sample{'s' if n != 1 else ''}: fewer than {MIN_SAMPLES} say little "
               f"(with 1 the interval has zero width, which reads as certainty)")
    else:
        msg = (f"a Wilcoxon p-value from {n} pair{'s' if n != 1 else ''}: with n pairs the exact two-sided p cannot "
               f"go below 2/2^n = {min(1.0, 2 * 0.5 ** n):.3g} (with 1 pair it is 1), so it cannot show a difference")
    warnings.warn(msg + "; use more test examples (e.g. a larger n_test) or seeds", TooFewSamplesWarning,
                  stacklevel=3)


def _as_array(x: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.size == 0:
        raise InvalidInputError(f"{name} is empty; there is nothing to summarise")
    if not np.isfinite(a).all():
        bad = np.flatnonzero(~np.isfinite(a))[:10].tolist()
        raise InvalidInputError(f"{name} has non-finite values at rows {bad}; a cost diverged or a solve failed")
    return a


def t_interval(x: Sequence[float] | np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """Student-t interval of the mean: x̄ ± t_{(1+level)/2, n−1} · s / √n (s with n − 1).

    With a single sample the interval is the point itself (there is no spread to estimate).
    """
    a = _as_array(x, "x")
    m = float(a.mean())
    if a.size == 1:
        return m, m
    half = float(_st.t.ppf(0.5 + level / 2, df=a.size - 1) * a.std(ddof=1) / math.sqrt(a.size))
    return m - half, m + half


def bootstrap_interval(
    x: Sequence[float] | np.ndarray, level: float = 0.95, n_resamples: int = 10000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean (``n_resamples`` resamples, seeded)."""
    a = _as_array(x, "x")
    rng = np.random.default_rng(seed)
    means = np.empty(n_resamples)
    chunk = max(1, _BATCH_NUMBERS // a.size)  # bound the memory of the resample matrix
    for start in range(0, n_resamples, chunk):
        k = min(chunk, n_resamples - start)
        means[start:start + k] = a[rng.integers(0, a.size, size=(k, a.size))].mean(axis=1)
    lo, hi = np.quantile(means, [0.5 - level / 2, 0.5 + level / 2])
    return float(lo), float(hi)


def bca_interval(
    x: Sequence[float] | np.ndarray, level: float = 0.95, n_resamples: int = 10000, seed: int = 0
) -> tuple[float, float]:
    """Bias-corrected and accelerated (BCa) bootstrap interval of the mean:
    ``scipy.stats.bootstrap((x,), mean, method="BCa")`` with ``n_resamples`` resamples drawn by
    ``numpy.random.default_rng(seed)`` (so a run's seed fixes it). BCa corrects the percentile
    interval for the skew of the mean's distribution, which right-skewed per-sample costs
    have. One sample, or samples that are all equal, give the point itself (the resamples
    have no spread, and BCa's correction is undefined)."""
    a = _as_array(x, "x")
    m = float(a.mean())
    if a.size < 2 or float(np.ptp(a)) == 0.0:
        return m, m
    res = _st.bootstrap((a,), np.mean, vectorized=True, n_resamples=n_resamples, confidence_level=level,
                        method="BCa", batch=max(1, _BATCH_NUMBERS // a.size), rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def mean_ci(
    x: Sequence[float] | np.ndarray, method: str = "t", level: float = 0.95, **kwargs
) -> tuple[float, tuple[float, float]]:
    """``(mean, (lo, hi))`` with the interval of ``method``: ``"t"`` (:func:`t_interval`),
    ``"bootstrap"`` (percentile, :func:`bootstrap_interval`) or ``"bca"`` (:func:`bca_interval`);
    ``kwargs`` (``n_resamples``, ``seed``) go to the bootstraps."""
    a = _as_array(x, "x")
    _warn_few(a.size, "interval")
    if method == "t":
        ci = t_interval(a, level)
    elif method == "bootstrap":
        ci = bootstrap_interval(a, level, **kwargs)
    elif method == "bca":
        ci = bca_interval(a, level, **kwargs)
    else:
        raise InvalidInputError(f"unknown interval method {method!r}; use one of {', '.join(map(repr, CI_METHODS))}")
    return float(a.mean()), ci


def _paired(robust, baseline) -> tuple[np.ndarray, np.ndarray]:
    """The two per-sample cost arrays of a paired test, checked to be of equal length."""
    r, b = _as_array(robust, "the robust scheme's costs"), _as_array(baseline, "the baseline's costs")
    if r.shape != b.shape:
        raise ShapeError(f"a paired test needs equal lengths, got {r.size} and {b.size} per-sample costs")
    return r, b


def wilcoxon_p(
    robust: Sequence[float] | np.ndarray, baseline: Sequence[float] | np.ndarray, alternative: str = "two-sided"
) -> float:
    """p-value of the paired Wilcoxon signed-rank test on ``robust − baseline``.

    ``alternative="less"`` tests whether Robust's costs are lower. Zero differences are
    dropped (scipy's ``zero_method="wilcox"``, Wilcoxon's original rule); if every difference
    is zero the schemes are indistinguishable and the p-value is 1.
    """
    r, b = _paired(robust, baseline)
    _warn_few(r.size, "p")
    d = r - b
    if not np.any(d != 0):
        return 1.0
    return float(_st.wilcoxon(r, b, zero_method="wilcox", alternative=alternative).pvalue)


def paired_mean_test(
    robust: Sequence[float] | np.ndarray, baseline: Sequence[float] | np.ndarray, alternative: str = "two-sided",
    level: float = 0.95, n_resamples: int = 10000, seed: int = 0, method: str = "BCa",
) -> dict[str, float | list[float]]:
    """A test of the mean of the paired differences d = robust − baseline (design §7.5).

    Returns ``{"mean_diff": d̄, "mean_diff_ci95": [lo, hi], "t_p": p}``: d̄ (negative: the
    robust scheme's mean cost is lower); the paired bootstrap interval of d̄
    (``scipy.stats.bootstrap`` with ``paired=True``, ``method`` ``"BCa"`` or ``"percentile"``,
    ``n_resamples`` resamples, seeded); and the p-value of the paired t-test
    (``scipy.stats.ttest_rel``; ``alternative="less"``: the robust scheme's mean is lower).
    Degenerate cases: every difference zero gives p = 1 and the interval [0, 0]; a constant
    nonzero difference gives p = 0 (in the direction of ``alternative``) and the interval
    [d̄, d̄]; one pair gives p = 1.
    """
    if alternative not in ("two-sided", "less", "greater"):
        raise InvalidInputError(f"alternative must be 'two-sided', 'less' or 'greater', got {alternative!r}")
    if method not in _PAIRED_METHODS:
        raise InvalidInputError(f"method must be 'BCa', 'percentile' or 'basic', got {method!r}")
    r, b = _paired(robust, baseline)
    _warn_few(r.size, "interval")
    d = r - b
    m = float(d.mean())
    if r.size < 2 or float(np.ptp(d)) == 0.0:
        if m == 0.0 or r.size < 2:
            p = 1.0
        else:
            p = 0.0 if (alternative == "two-sided" or (alternative == "less") == (m < 0)) else 1.0
        return {"mean_diff": m, "mean_diff_ci95": [m, m], "t_p": p}
    p = float(_st.ttest_rel(r, b, alternative=alternative).pvalue)
    res = _st.bootstrap((r, b), lambda x, y, axis=-1: np.mean(x - y, axis=axis), paired=True, vectorized=True,
                        n_resamples=n_resamples, confidence_level=level, method=method,
                        rng=np.random.default_rng(seed))
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return {"mean_diff": m, "mean_diff_ci95": [lo, hi], "t_p": p}


def stratified_wilcoxon_p(
    strata: Sequence[tuple[Sequence[float] | np.ndarray, Sequence[float] | np.ndarray]], alternative: str = "two-sided"
) -> dict[str, float]:
    """The stratified Wilcoxon signed-rank test: paired per-sample costs in independent strata.

    One stratum per seed (its own test set, its own trained models). Each stratum's
    signed-rank statistic of ``robust − baseline`` (ranks of |d| within the stratum, zero
    differences dropped, ties averaged) is centred on its null mean; their sum, over the square
    root of the sum of the null variances (tie-corrected), is compared with the normal
    distribution. One stratum gives scipy's normal approximation of the ordinary test.

    It pools the per-sample evidence of all seeds: it asks whether the robust scheme's models
    beat the baseline's models across test examples, consistently over these seeds. It does
    not replace a test across seeds (which asks whether a new seed would), it complements it
    when there are too few seeds for one.

    Returns:
        ``{"p": p-value, "z": the normal statistic (negative: robust lower), "n": differences used}``.
    """
    if alternative not in ("two-sided", "less", "greater"):
        raise InvalidInputError(f"alternative must be 'two-sided', 'less' or 'greater', got {alternative!r}")
    T, V, used = 0.0, 0.0, 0
    for robust, baseline in strata:
        r, b = _paired(robust, baseline)
        d = r - b
        d = d[d != 0]
        n = d.size
        if n == 0:
            continue
        ranks = _st.rankdata(np.abs(d))
        T += float(ranks[d > 0].sum()) - n * (n + 1) / 4.0
        _, ties = np.unique(ranks, return_counts=True)
        V += n * (n + 1) * (2 * n + 1) / 24.0 - float((ties ** 3 - ties).sum()) / 48.0
        used += n
    if used == 0 or V <= 0:
        return {"p": 1.0, "z": 0.0, "n": used}
    z = T / math.sqrt(V)
    if alternative == "two-sided":
        p = 2.0 * _st.norm.sf(abs(z))
    elif alternative == "less":
        p = _st.norm.cdf(z)
    else:
        p = _st.norm.sf(z)
    return {"p": float(min(1.0, p)), "z": float(z), "n": used}


def improvement_pct(robust_mean: float, baseline_mean: float) -> float:
    """100 · (baseline − robust) / |baseline|: positive when Robust's mean cost is lower."""
    if baseline_mean == 0:
        return 0.0 if robust_mean == 0 else float("-inf") if robust_mean > 0 else float("inf")
    return float(100.0 * (baseline_mean - robust_mean) / abs(baseline_mean))


def _improvement_of_means(robust: np.ndarray, baseline: np.ndarray, axis: int = -1) -> np.ndarray:
    """100 · (mean(baseline) − mean(robust)) / |mean(baseline)| along ``axis`` (vectorised)."""
    mb, mr = np.mean(baseline, axis=axis), np.mean(robust, axis=axis)
    with np.errstate(divide="ignore", invalid="ignore"):
        return 100.0 * (mb - mr) / np.abs(mb)


def improvement_interval(
    robust: Sequence[float] | np.ndarray, baseline: Sequence[float] | np.ndarray, level: float = 0.95,
    n_resamples: int = 10000, seed: int = 0, method: str = "BCa",
) -> list[float | None]:
    """The paired bootstrap interval ``[lo, hi]`` of :func:`improvement_pct` of the means,
    100 · (mean(baseline) − mean(robust)) / |mean(baseline)|.

    ``scipy.stats.bootstrap((robust, baseline), ..., paired=True, method=method)`` (``"BCa"``,
    ``"percentile"`` or ``"basic"``): each resample draws the same test examples for both
    schemes, so the interval accounts for their pairing. The resamples come from
    ``numpy.random.default_rng(seed)``; with the same ``seed`` and ``n_resamples`` they are those
    of :func:`paired_mean_test`'s interval of the mean difference. Degenerate cases: one pair
    gives the point itself; equal costs on every example give ``[0, 0]``; a baseline whose mean
    cost is zero (no finite improvement) gives ``[None, None]``.
    """
    if method not in _PAIRED_METHODS:
        raise InvalidInputError(f"method must be 'BCa', 'percentile' or 'basic', got {method!r}")
    r, b = _paired(robust, baseline)
    point = improvement_pct(float(r.mean()), float(b.mean()))
    if not math.isfinite(point):
        return [None, None]
    if r.size < 2 or not np.any(r != b):
        return [point, point]
    if float(np.ptp(r)) == 0.0 and float(np.ptp(b)) == 0.0:  # every resample gives the same means
        return [point, point]
    with warnings.catch_warnings():
        # a resample whose baseline mean is 0 gives ±inf; BCa then says so with NaN (-> null)
        warnings.simplefilter("ignore", RuntimeWarning)
        res = _st.bootstrap((r, b), _improvement_of_means, paired=True, vectorized=True, n_resamples=n_resamples,
                            confidence_level=level, method=method, rng=np.random.default_rng(seed))
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return [lo if math.isfinite(lo) else None, hi if math.isfinite(hi) else None]


def summarize(
    x: Sequence[float] | np.ndarray, method: str = "t", level: float = 0.95, **kwargs
) -> dict[str, object]:
    """``{"mean": float, "ci95": [lo, hi], "per_sample": [...]}``, the results.json entry."""
    a = _as_array(x, "per-sample costs")
    m, (lo, hi) = mean_ci(a, method, level, **kwargs)
    return {"mean": m, "ci95": [lo, hi], "per_sample": [float(v) for v in a]}
