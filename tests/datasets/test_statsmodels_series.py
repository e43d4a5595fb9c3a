"""Real series from the statsmodels wheel: offline loading, windowing, per-window scaling."""

from __future__ import annotations

import numpy as np
import pytest

from robustgame.datasets import statsmodels_series as sms
from robustgame.errors import ConfigError

LENGTHS = {"sunspots": 309, "nile": 100, "elnino": 732, "co2_weekly": 2284, "co2_monthly": 526,
           "macro_realgdp_growth": 202, "macro_infl": 203, "macro_unemp": 203, "macro_tbilrate": 203,
           "macro_realint": 203, "elec_equip": 257}


@pytest.mark.parametrize("name", sms.available_series())
def test_every_series_loads_offline(name, monkeypatch):
    # the download helpers must never be touched
    import statsmodels.datasets as d

    def no_download(*a, **k):
        raise AssertionError("download helper called")

    monkeypatch.setattr(d, "get_rdataset", no_download)
    monkeypatch.setattr(d, "webuse", no_download)
    x = sms.load_series(name)
    assert x.ndim == 1 and len(x) == LENGTHS[name] and np.isfinite(x).all()
    assert "public domain" in sms.licence(name).lower()


def test_windows_are_standardised_by_their_history_only():
    x = sms.load_series("nile")
    h, f, src = sms.series_windows(["nile"], 10, 5, stride=2)
    starts = np.arange(0, len(x) - 15 + 1, 2)
    assert h.shape == (len(starts), 10) and f.shape == (len(starts), 5) and (src == 0).all()
    for j, i in ((0, starts[0]), (7, starts[7]), (len(starts) - 1, starts[-1])):
        hist, fut = x[i:i + 10], x[i + 10:i + 15]
        m, s = hist.mean(), hist.std()
        np.testing.assert_allclose(h[j], (hist - m) / s, atol=1e-12)
        np.testing.assert_allclose(f[j], (fut - m) / s, atol=1e-12)
    np.testing.assert_allclose(h.mean(1), 0, atol=1e-12)
    np.testing.assert_allclose(h.std(1), 1, atol=1e-12)


def test_windows_several_series_and_cap():
    h, f, src = sms.series_windows(["nile", "sunspots"], 25, 25, stride=1, max_per_series=10)
    assert h.shape == (20, 25) and np.array_equal(np.bincount(src), [10, 10])


def test_errors():
    with pytest.raises(ConfigError, match="Did you mean 'nile'"):
        sms.load_series("nil")
    with pytest.raises(ConfigError, match="fewer than H"):
        sms.series_windows(["nile"], 60, 50)
    with pytest.raises(ConfigError, match="stride"):
        sms.series_windows(["nile"], 5, 5, stride=0)
