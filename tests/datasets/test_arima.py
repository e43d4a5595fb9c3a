"""ARIMA dataset: shapes, seeding, the statistics of what it draws, the real-series split, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats

from robustgame import make
from robustgame.datasets.arima import arma11_recursion
from robustgame.errors import ConfigError

SMALL = dict(n_train=400, n_test=100, n_ood=300, n_extra=200)


def recovered_innovations(s, mu, alpha, beta):
    """Invert s_{t+1} = μ + α s_t + β w_{t-1} + w_t given the parameters (w_{-1} = 0)."""
    w = np.zeros((s.shape[0], s.shape[1] - 1))
    prev = np.zeros(s.shape[0])
    for t in range(s.shape[1] - 1):
        w[:, t] = s[:, t + 1] - mu - alpha * s[:, t] - beta * prev
        prev = w[:, t]
    return w


def series(ds, split):
    td = ds.split(split)
    return torch.cat([td["history"], td["future"]], dim=1)[..., 0].numpy()


def test_shapes_info_and_registry():
    ds = make("dataset", "arima", seed=0, **SMALL)
    assert ds.split_names == ("train", "test", "ood", "extra", "real")
    i = ds.info
    assert (i.history_len, i.in_channels, i.horizon, i.out_channels, i.state_dim, i.dt) == (25, 1, 25, 1, 1, None)
    assert i.adversary_channels is None and i.channel_names == ["s"]
    for split, n in (("train", 400), ("test", 100), ("ood", 300), ("extra", 200)):
        td = ds.split(split)
        assert td.batch_size == torch.Size([n])
        assert td["history"].shape == (n, 25, 1) and td["future"].shape == (n, 25, 1) and td["x0"].shape == (n, 1)
        assert td["history"].dtype == torch.float32
        assert torch.all(td["x0"] == 1.0) and torch.all(td["history"][:, 0] == 1.0)  # x0 = s_0 = 1
    # defaults of the paper's sizes
    d = make("dataset", "arima")
    assert d.sizes == {"train": 4000, "test": 1000, "ood": 1000, "extra": 4000}
    assert make("dataset", "arima", seed=0, dtype="float64", n_train=8, real_series=()).split("train")[
        "future"].dtype == torch.float64


def test_same_seed_same_data_independent_of_order():
    a = make("dataset", "arima", seed=7, **SMALL)
    b = make("dataset", "arima", seed=7, **SMALL)
    ood_first = b.split("ood")  # another order of generation
    assert torch.equal(a.split("train")["history"], b.split("train")["history"])
    assert torch.equal(a.split("ood")["future"], ood_first["future"])
    c = make("dataset", "arima", seed=8, **SMALL)
    assert not torch.equal(a.split("train")["future"], c.split("train")["future"])
    # splits are distinct draws
    assert not torch.equal(a.split("train")["future"][:100], a.split("test")["future"])
    # the returned TensorDict is a copy
    td = a.split("test")
    td["history"].zero_()
    assert a.split("test")["history"].abs().sum() > 0


def test_recursion_with_known_parameters():
    w = np.array([[0.5, -1.0, 2.0]])
    s = arma11_recursion(0.1, 0.5, 0.3, w, 1.0)
    # by hand: s1 = .1 + .5 + 0 + .5 = 1.1 ; s2 = .1 + .55 + .15 - 1 = -.2 ; s3 = .1 - .1 - .3 + 2 = 1.7
    np.testing.assert_allclose(s, [[1.0, 1.1, -0.2, 1.7]], atol=1e-15)


@pytest.mark.parametrize("split, sigma", [("train", 0.01), ("ood", 0.05), ("extra", 0.01)])
def test_recovered_innovations_have_std_sigma(split, sigma):
    ds = make("dataset", "arima", seed=1, dtype="float64", **SMALL)
    m = ds.metadata(split)
    w = recovered_innovations(series(ds, split), m["mu"], m["alpha"], m["beta"])
    n = w.size
    # sample variance of n i.i.d. normals: relative std sqrt(2/n); allow 5 of those
    assert abs(w.var() / sigma**2 - 1) < 5 * np.sqrt(2 / n)
    assert abs(w.mean()) < 5 * sigma / np.sqrt(n)
    # independent over time: lag-1 autocorrelation ~ 0
    assert abs(np.corrcoef(w[:, 1:].ravel(), w[:, :-1].ravel())[0, 1]) < 5 / np.sqrt(n)


def test_ood_differs_only_in_sigma():
    ds = make("dataset", "arima", seed=0, dtype="float64", n_train=2000, n_ood=2000, real_series=())
    tr, od = ds.metadata("train"), ds.metadata("ood")
    assert float(tr["sigma"]) == 0.01 and float(od["sigma"]) == 0.05
    for k, (lo, hi) in (("mu", (0.0, 1.0)), ("alpha", (0.0, 0.9)), ("beta", (0.0, 1.0))):
        assert tr[k].min() >= lo and tr[k].max() <= hi and od[k].min() >= lo and od[k].max() <= hi
        # the same uniform law in both splits (and indeed uniform on the documented range)
        assert stats.ks_2samp(tr[k], od[k]).pvalue > 1e-3
        assert stats.kstest(tr[k], "uniform", args=(lo, hi - lo)).pvalue > 1e-3
    # with the draws' σ factored out, the OoD innovations are the training law: recover them
    w_tr = recovered_innovations(series(ds, "train"), tr["mu"], tr["alpha"], tr["beta"]) / 0.01
    w_od = recovered_innovations(series(ds, "ood"), od["mu"], od["alpha"], od["beta"]) / 0.05
    assert stats.ks_2samp(w_tr.ravel()[:20000], w_od.ravel()[:20000]).pvalue > 1e-3


def test_matches_statsmodels_draw_for_draw():
    from statsmodels.tsa.arima_process import arma_generate_sample

    ds = make("dataset", "arima", seed=3, dtype="float64", n_train=5, s0="stationary", real_series=())
    m = ds.metadata("train")
    s = series(ds, "train")
    # replay the dataset's generator: 3 x 5 uniforms for μ, α, β, then the innovations
    from robustgame.datasets.base import split_seed

    rng = np.random.default_rng(split_seed(3, "arima", "train"))
    rng.uniform(size=15)
    z = rng.standard_normal((5, 49))
    for i in range(5):
        mean = m["mu"][i] / (1 - m["alpha"][i])
        rows = iter(z[i])
        def draws(size, rows=rows):
            return np.array([next(rows) for _ in range(int(np.prod(size)))])

        ref = arma_generate_sample([1, -m["alpha"][i]], [1, m["beta"][i]], 49, scale=0.01, distrvs=draws, burnin=0)
        np.testing.assert_allclose(s[i, 1:], ref + mean, atol=1e-12)
        assert s[i, 0] == pytest.approx(mean)


def test_stationary_moments_against_statsmodels():
    from statsmodels.tsa.arima_process import ArmaProcess

    # fixed parameters, many series: the marginal mean and variance at late t match theory
    ds = make("dataset", "arima", seed=4, dtype="float64", n_train=6000, mu_range=(0.5, 0.5),
              alpha_range=(0.6, 0.6), beta_range=(0.4, 0.4), sigma=1.0, s0="stationary", real_series=())
    s = series(ds, "train")[:, -1]
    proc = ArmaProcess.from_coeffs([0.6], [0.4])
    var = proc.acovf(1)[0]  # unit innovation variance
    assert abs(s.mean() - 0.5 / 0.4) < 5 * np.sqrt(var / s.size)
    assert abs(s.var() / var - 1) < 5 * np.sqrt(2 / s.size)


def test_normalizer_is_fit_on_train():
    ds = make("dataset", "arima", seed=0, dtype="float64", **SMALL)
    tr = ds.split("train")
    n = ds.normalizer
    assert n.history_mean.item() == pytest.approx(tr["history"].mean().item(), rel=1e-12)
    assert n.future_std.item() == pytest.approx(tr["future"].std(unbiased=False).item(), rel=1e-12)


def test_real_split_scaling_and_no_leakage():
    from robustgame.datasets.statsmodels_series import series_windows

    ds = make("dataset", "arima", seed=0, dtype="float64", n_train=300, real_series=("nile", "sunspots"),
              real_stride=3)
    td = ds.split("real")
    hz, fz, src = series_windows(("nile", "sunspots"), 25, 25, 3)
    n = hz.shape[0]
    assert td.batch_size == torch.Size([n]) and td["history"].shape == (n, 25, 1) and td["x0"].shape == (n, 1)
    m = ds.metadata("real")
    tr = ds.split("train")["history"][..., 0].numpy()[m["train_index"]]
    h, f = td["history"][..., 0].numpy(), td["future"][..., 0].numpy()
    # each real history has the mean and std of the training history it was matched to
    np.testing.assert_allclose(h.mean(1), tr.mean(1), atol=1e-10)
    np.testing.assert_allclose(h.std(1), tr.std(1), rtol=1e-8)
    # and the future went through the same affine map (fit on the history only)
    a = tr.std(1, keepdims=True)
    b = tr.mean(1, keepdims=True)
    np.testing.assert_allclose(f, b + a * fz, atol=1e-10)
    assert set(src.tolist()) == {0, 1} and list(m["series_names"]) == ["nile", "sunspots"]


def test_errors():
    with pytest.raises(ConfigError, match=r"inside \(-1, 1\)"):
        make("dataset", "arima", alpha_range=(0.0, 1.0))
    with pytest.raises(ConfigError, match="low <= high"):
        make("dataset", "arima", mu_range=(1.0, 0.0))
    with pytest.raises(ConfigError, match="n_train"):
        make("dataset", "arima", n_train=0)
    with pytest.raises(ConfigError, match="sigma_ood"):
        make("dataset", "arima", sigma_ood=-1.0)
    with pytest.raises(ConfigError, match="s0"):
        make("dataset", "arima", s0="mean")
    with pytest.raises(ConfigError, match="did you mean 'n_test'"):
        make("dataset", "arima", n_tset=3)
    with pytest.raises(ConfigError, match="Did you mean 'sunspots'"):
        make("dataset", "arima", real_series=["sunspot"])
    ds = make("dataset", "arima", n_train=4, real_series=())
    assert "real" not in ds.split_names
    with pytest.raises(ConfigError, match="no split 'valid'"):
        ds.split("valid")


def test_golden_values_same_on_every_machine():
    # fixed numbers: a change of seeding, draw order or recursion (or of numpy's streams) shows here
    ds = make("dataset", "arima", seed=0, dtype="float64", n_train=3, real_series=())
    m = ds.metadata("train")
    np.testing.assert_allclose(m["mu"], [0.40339901, 0.16319155, 0.42753089], atol=1e-8)
    np.testing.assert_allclose(m["alpha"], [0.66188129, 0.23417069, 0.31881101], atol=1e-8)
    np.testing.assert_allclose(m["beta"], [0.86547064, 0.85927187, 0.85602564], atol=1e-8)
    np.testing.assert_allclose(ds.split("train")["future"][:, -1, 0].numpy(), [1.17821441, 0.21260442, 0.64305318],
                               atol=1e-8)
