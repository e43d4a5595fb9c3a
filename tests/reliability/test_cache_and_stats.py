"""The dataset cache detects tampered or incomplete files; statistics warn with too few samples (issue 16)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from robustgame.datasets.cache import DiskCache
from robustgame.results import stats

PARAMS = {"n": 3, "seed": 0}


def _saved(tmp_path):
    c = DiskCache(tmp_path)
    arrays = {"history": np.arange(12.0).reshape(3, 4), "future": np.ones((3, 2))}
    path = c.save("arima", "train", PARAMS, arrays)
    return c, path, arrays


def _rewrite(path, change):
    """Edit a cache file's arrays but keep its __params__ (what a tamperer or a buggy tool does)."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_an_untouched_file_loads_without_a_warning(tmp_path):
    c, _, arrays = _saved(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = c.load("arima", "train", PARAMS)
    assert set(got) == set(arrays) and np.array_equal(got["history"], arrays["history"])


@pytest.mark.parametrize("change", [
    lambda a: a["history"].__setitem__((0, 0), 99.0),       # a value edited
    lambda a: a.pop("future"),                               # a key removed
    lambda a: a.__setitem__("extra", np.zeros(2)),           # a key added
    lambda a: a.pop("__sha256__"),                           # a file without a hash (older format)
    lambda a: a.__setitem__("history", a["history"].astype(np.float32)),  # same values, other dtype
])
def test_tampered_arrays_with_matching_params_are_regenerated(tmp_path, change):
    c, path, _ = _saved(tmp_path)
    _rewrite(path, change)
    with pytest.warns(RuntimeWarning, match="content hash"):
        assert c.load("arima", "train", PARAMS) is None


def test_the_normalizer_file_is_checked_too(tmp_path):
    c = DiskCache(tmp_path)
    path = c.save_normalizer("arima", PARAMS, {"history_mean": np.zeros(2), "history_std": np.ones(2)})
    assert c.load_normalizer("arima", PARAMS) is not None
    _rewrite(path, lambda a: a.__setitem__("history_std", np.full(2, 1e-9)))
    with pytest.warns(RuntimeWarning, match="content hash"):
        assert c.load_normalizer("arima", PARAMS) is None


@pytest.mark.parametrize("n", [1, 2, 4])
def test_too_few_samples_warn_that_intervals_and_p_values_need_more(n):
    x = np.linspace(1.0, 2.0, n)
    with pytest.warns(stats.TooFewSamplesWarning, match=f"{n} sample"):
        stats.mean_ci(x)
    with pytest.warns(stats.TooFewSamplesWarning, match=f"{n} pair"):
        stats.wilcoxon_p(x, x + 1.0)


def test_enough_samples_do_not_warn():
    x = np.linspace(1.0, 2.0, stats.MIN_SAMPLES)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m, (lo, hi) = stats.mean_ci(x)
        p = stats.wilcoxon_p(x, x + np.arange(1.0, stats.MIN_SAMPLES + 1))
    assert lo < m < hi and p < 1.0


def test_a_single_sample_warns_instead_of_a_silent_zero_width_interval_and_p_1():
    with pytest.warns(stats.TooFewSamplesWarning, match="zero width"):
        m, (lo, hi) = stats.mean_ci([3.0])
    assert m == lo == hi == 3.0  # the numbers stay what they were; the warning says what they are worth
    with pytest.warns(stats.TooFewSamplesWarning, match="1 pair:"):
        assert stats.wilcoxon_p([1.0], [2.0]) == 1.0
