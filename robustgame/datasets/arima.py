"""The paper's synthetic ARIMA data (design §4, paper §IV-B).

Each series follows the ARMA(1,1) recursion with a constant

    s_{t+1} = μ + α s_t + β w_{t-1} + w_t,    w_t ~ 𝒩(0, σ²) i.i.d.,

with its own μ, α, β drawn uniformly from ``mu_range``, ``alpha_range``, ``beta_range``.
T = H + F values s_0..s_{T-1} are kept: history = s_0..s_{H-1}, future = s_H..s_{T-1}
(H = F = 25 by default, T = 50), p = q = n = 1, and x0 = 1 for every sample (the controller's
initial state, design §4).

Choices the paper leaves open (documented defaults, all configurable):

* ``alpha_range = (0, 0.9)``: stationary (|α| < 1 is enforced), and bounded away from 1 so
  the levels μ/(1-α) stay within [0, 10] instead of differing by orders of magnitude
  between series (the same lab's earlier code drew α ~ U(0, 1)).
* ``mu_range = (0, 1)`` and ``beta_range = (0, 1)`` as in that code (β does not affect
  stationarity; β < 1 keeps the process invertible).
* ``s0 = 1.0``: every series starts at 1 (with w_{-1} = 0), as in that code, so a history
  shows the transient from 1 towards the series' own level μ/(1-α), which is what makes the
  future forecastable from the history. ``s0="stationary"`` starts each series at its
  stationary mean instead (then the recursion is exactly statsmodels'
  ``arma_generate_sample`` plus the mean; the tests check this draw for draw).

Splits: ``"train"`` (``n_train`` = 4000), ``"test"`` (1000), ``"ood"`` (1000; σ = ``sigma_ood``
= 0.05 instead of 0.01, everything else the same distribution), ``"extra"`` (fresh draws from
the training distribution for the Data Added scheme; ``n_extra`` defaults to ``n_train``) and,
unless ``real_series=()``, ``"real"``: windows of real series (see below).

The ``"real"`` split: windows of the real series of
:mod:`robustgame.datasets.statsmodels_series` (``real_series``, every ``real_stride`` steps),
each standardised with its own history's mean and std (nothing from its future), then given
the history mean and std of a training window drawn at random (seeded). So the level and
spread of the real histories are distributed exactly like the training histories', and a
forecaster trained here sees inputs on its training scale but dynamics it never saw.

Every split draws from its own generator, seeded from ``(seed, "arima", split)`` by
:func:`~robustgame.datasets.base.split_seed`, so the same seed gives the same data on every
machine, whatever splits are asked for and in which order. Generation takes milliseconds,
so nothing is cached on disk (``cache_dir`` is accepted and ignored).

Example::

    >>> ds = make("dataset", "arima", seed=0, n_train=64)
    >>> ds.split("train")["history"].shape
    torch.Size([64, 25, 1])
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDict

from robustgame.datasets.base import DatasetInfo, ForecastDataset, check_size, split_seed
from robustgame.errors import ConfigError
from robustgame.registry import register

__all__ = ["ArimaDataset", "arma11_recursion"]


def arma11_recursion(mu, alpha, beta, w, s0) -> np.ndarray:
    """The recursion s_{t+1} = μ + α s_t + β w_{t-1} + w_t, vectorised over series.

    Args:
        mu, alpha, beta: ``[N]`` (or scalars) per-series parameters.
        w: ``[N, T-1]`` innovations w_0..w_{T-2} (w_{-1} = 0).
        s0: ``[N]`` or scalar starting values s_0.

    Returns:
        ``[N, T]``: s_0..s_{T-1}.
    """
    w = np.asarray(w, dtype=np.float64)
    n, steps = w.shape
    mu, alpha, beta = (np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)) for v in (mu, alpha, beta))
    s = np.empty((n, steps + 1))
    s[:, 0] = np.broadcast_to(np.asarray(s0, dtype=np.float64), (n,))
    w_prev = np.zeros(n)
    for t in range(steps):
        s[:, t + 1] = mu + alpha * s[:, t] + beta * w_prev + w[:, t]
        w_prev = w[:, t]
    return s


def _check_range(name: str, r, open_unit: bool = False) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in r)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a pair (low, high) of numbers, got {r!r}.") from None
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo > hi:
        raise ConfigError(f"{name} must be a finite pair with low <= high, got {r!r}.")
    if open_unit and not (-1.0 < lo and hi < 1.0):
        raise ConfigError(f"{name} must lie inside (-1, 1) so every series is stationary (|α| < 1), got {r!r}.")
    return lo, hi


@register("dataset", "arima")
class ArimaDataset(ForecastDataset):
    """Synthetic ARMA(1,1)-with-constant series, one (μ, α, β) per series (module docstring).

    Args:
        seed, dtype, cache_dir, cache: see :class:`~robustgame.datasets.base.ForecastDataset`.
        n_train, n_test, n_ood: split sizes (4000, 1000, 1000).
        n_extra: size of the Data Added pool (default: ``n_train``).
        history_len, horizon: H and F (25, 25).
        sigma, sigma_ood: innovation std of train/test/extra and of the OoD split (0.01, 0.05).
        mu_range, alpha_range, beta_range: uniform ranges of the per-series parameters.
        s0: starting value s_0 (a number, default 1.0) or ``"stationary"`` for μ/(1-α).
        x0: the controller's initial state for every sample (1.0).
        real_series: names of statsmodels series for the ``"real"`` split (``()``: no such split).
        real_stride: steps between consecutive real windows (5).
    """

    name = "arima"

    def __init__(self, seed: int = 0, dtype="float32", cache_dir=None, cache: bool = True, *,
                 n_train: int = 4000, n_test: int = 1000, n_ood: int = 1000, n_extra: int | None = None,
                 history_len: int = 25, horizon: int = 25, sigma: float = 0.01, sigma_ood: float = 0.05,
                 mu_range: Sequence[float] = (0.0, 1.0), alpha_range: Sequence[float] = (0.0, 0.9),
                 beta_range: Sequence[float] = (0.0, 1.0), s0: float | str = 1.0, x0: float = 1.0,
                 real_series: Sequence[str] | None = None, real_stride: int = 5) -> None:
        super().__init__(seed=seed, dtype=dtype, cache_dir=cache_dir, cache=cache)
        self.sizes = {"train": check_size("n_train", n_train), "test": check_size("n_test", n_test),
                      "ood": check_size("n_ood", n_ood),
                      "extra": check_size("n_extra", n_train if n_extra is None else n_extra)}
        self.history_len = check_size("history_len", history_len)
        self.horizon = check_size("horizon", horizon)
        for nm, v in (("sigma", sigma), ("sigma_ood", sigma_ood)):
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ConfigError(f"{nm} must be a positive number, got {v!r}.")
        self.sigma, self.sigma_ood = float(sigma), float(sigma_ood)
        self.mu_range = _check_range("mu_range", mu_range)
        self.alpha_range = _check_range("alpha_range", alpha_range, open_unit=True)
        self.beta_range = _check_range("beta_range", beta_range)
        if isinstance(s0, str):
            if s0 != "stationary":
                raise ConfigError(f"s0 must be a number or 'stationary', got {s0!r}.")
        elif not np.isfinite(float(s0)):
            raise ConfigError(f"s0 must be finite, got {s0!r}.")
        self.s0 = s0
        if not np.isfinite(float(x0)):
            raise ConfigError(f"x0 must be finite, got {x0!r}.")
        self.x0 = float(x0)
        if real_series is None:
            from robustgame.datasets.statsmodels_series import DEFAULT_SERIES

            real_series = DEFAULT_SERIES
        if isinstance(real_series, str):
            real_series = (real_series,)
        self.real_series = tuple(real_series)
        if self.real_series:
            from robustgame.datasets.statsmodels_series import _check_name

            for s in self.real_series:
                _check_name(s)
        self.real_stride = check_size("real_stride", real_stride)
        self.split_names = ("train", "test", "ood", "extra") + (("real",) if self.real_series else ())

    @property
    def info(self) -> DatasetInfo:
        return DatasetInfo(history_len=self.history_len, in_channels=1, horizon=self.horizon, out_channels=1,
                           state_dim=1, adversary_channels=None, channel_names=["s"], dt=None,
                           future_channel_names=["s"], ego_channels=[0])

    def _draw(self, split: str, n: int, sigma: float, extra: int = 0) -> dict[str, np.ndarray]:
        rng = np.random.default_rng(split_seed(self.seed, "arima", split))
        mu = rng.uniform(*self.mu_range, size=n)
        alpha = rng.uniform(*self.alpha_range, size=n)
        beta = rng.uniform(*self.beta_range, size=n)
        steps = self.history_len + self.horizon - 1
        w = sigma * rng.standard_normal((n, steps))
        if extra:  # drawn after the split's own innovations, so the split is a prefix of the long series
            w = np.concatenate([w, sigma * rng.standard_normal((n, extra))], axis=1)
        s0 = mu / (1.0 - alpha) if self.s0 == "stationary" else float(self.s0)
        s = arma11_recursion(mu, alpha, beta, w, s0)
        # meta_w and meta_s0 keep the generator's inputs per window (the innovations w_0..w_{T-2} of
        # the window only, not a long split's continuation), so a process-level adversary can
        # regenerate the window from (μ, α, β, s_0, w) (:mod:`robustgame.datasets.arima_torch`); they
        # are side information and change no split's history, future or x0
        return {"history": s[:, : self.history_len, None], "future": s[:, self.history_len:, None],
                "x0": np.full((n, 1), self.x0), "meta_mu": mu, "meta_alpha": alpha, "meta_beta": beta,
                "meta_sigma": np.asarray(sigma), "meta_w": w[:, :steps].copy(),
                "meta_s0": np.broadcast_to(np.asarray(s0, dtype=np.float64), (n,)).copy()}

    def _generate(self, split: str) -> dict[str, np.ndarray]:
        if split == "real":
            return self._real()
        sigma = self.sigma_ood if split == "ood" else self.sigma
        return self._draw(split, self.sizes[split], sigma)

    def long_split(self, split: str, steps: int) -> TensorDict:
        """Split ``split``'s series continued K = ``steps`` values, for closed-loop episodes.

        Returns a TensorDict ``[N]`` with ``"series"`` ``[N, H + F + K, 1]`` and ``"x0"``
        ``[N, 1]``. The same generator draws them: the first H + F values of row i are exactly
        row i of ``split(split)`` (history then future), then the recursion runs on with fresh
        innovations of the split's σ. ``"real"`` has no continuation (its windows end where the
        real series does).
        """
        self._check_split(split)
        if split == "real":
            raise ConfigError("the 'real' split has no long series (its windows are cut from finite real series); "
                              f"use one of {[s for s in self.split_names if s != 'real']}.")
        d = self._draw(split, self.sizes[split], self.sigma_ood if split == "ood" else self.sigma,
                       extra=check_size("steps", steps))
        series = np.concatenate([d["history"], d["future"]], axis=1)
        return TensorDict({"series": torch.as_tensor(series).to(self.dtype),
                           "x0": torch.as_tensor(d["x0"]).to(self.dtype)}, batch_size=[series.shape[0]])

    def arma_process(self, split: str) -> dict[str, np.ndarray]:
        """The generator's inputs of split ``split``, per window: ``mu``, ``alpha``, ``beta``,
        ``s0`` ``[N]``, the innovations ``w`` ``[N, H + F − 1]`` (w_0..w_{T−2}) and the
        innovations' std ``sigma`` (a scalar), float64, from which
        :func:`~robustgame.datasets.arima_torch.arma11_torch` regenerates the split's windows
        (history then future) exactly. ``"real"`` has none (its windows are real series)."""
        self._check_split(split)
        if split == "real":
            raise ConfigError("the 'real' split has no generator (its windows are cut from real series); use one of "
                              f"{[s for s in self.split_names if s != 'real']}.")
        meta = self.metadata(split)
        return {k: np.asarray(meta[k], dtype=np.float64) for k in ("mu", "alpha", "beta", "s0", "w", "sigma")}

    def _real(self) -> dict[str, np.ndarray]:
        from robustgame.datasets.statsmodels_series import series_windows

        hz, fz, src = series_windows(self.real_series, self.history_len, self.horizon, self.real_stride)
        train = self.split("train")["history"][..., 0].double().numpy()
        rng = np.random.default_rng(split_seed(self.seed, "arima", "real"))
        pick = rng.integers(0, train.shape[0], size=hz.shape[0])
        m = train[pick].mean(axis=1, keepdims=True)
        s = train[pick].std(axis=1, keepdims=True)
        return {"history": (m + s * hz)[..., None], "future": (m + s * fz)[..., None],
                "x0": np.full((hz.shape[0], 1), self.x0), "meta_source": src,
                "meta_series_names": np.asarray(self.real_series), "meta_train_index": pick}
