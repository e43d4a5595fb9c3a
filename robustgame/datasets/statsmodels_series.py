"""Real univariate series shipped inside the statsmodels wheel, cut into (H, F) windows.

These are an extra out-of-distribution test set for forecasters trained on the synthetic
ARIMA data: real dynamics (quasi-periodic, trending, seasonal, regime changes) that no
single ARMA(1,1) setting produces. The ARIMA dataset offers them as its ``"real"`` split
(:class:`robustgame.datasets.arima.ArimaDataset`, option ``real_series``), already scaled to
its training data, so the runner can use it as a fourth test condition with the same
shapes as the other ARIMA splits; the functions here are the building blocks.

Every series is read from the files inside the installed wheel with
``statsmodels.datasets.<module>.load_pandas()``; nothing is downloaded (``get_rdataset`` and
``webuse`` are never used). All of them are marked public domain in their module's
``COPYRIGHT`` string (``copper``, which "retains all rights", and ``interest_inflation``,
whose licence field is empty, are left out on purpose).

========================  =======  ====================================================
name                      length   what
========================  =======  ====================================================
``sunspots``              309      yearly sunspot activity 1700-2008 (~11-year cycle)
``nile``                  100      yearly Nile volume at Aswan 1871-1970 (change point)
``elnino``                732      monthly sea-surface temperature 1950-2010
``co2_weekly``            2284     Mauna Loa CO2, weekly 1958-2001 (59 gaps interpolated)
``co2_monthly``           526      the same, monthly means
``macro_realgdp_growth``  202      US real GDP growth, 400·Δlog, quarterly 1959-2009
``macro_infl``            203      US inflation, quarterly
``macro_unemp``           203      US unemployment rate, quarterly
``macro_tbilrate``        203      US 3-month T-bill rate, quarterly
``macro_realint``         203      US real interest rate, quarterly
``elec_equip``            257      euro-area electrical equipment orders, monthly
========================  =======  ====================================================

Windowing (:func:`series_windows`): consecutive values ``x[i : i+H]`` (history) and
``x[i+H : i+H+F]`` (future) every ``stride`` steps. Each window is standardised with the mean
and standard deviation of **its history only**, and the future with the same two numbers, so
nothing of the future leaks into the scaling (a trend or a level shift after the history
stays visible as such). Windows whose history is constant are dropped.
"""

from __future__ import annotations

import importlib
from typing import Callable, Sequence

import numpy as np

from robustgame.errors import ConfigError, ShapeError

__all__ = ["SERIES", "DEFAULT_SERIES", "available_series", "load_series", "series_windows", "licence"]


def _module(name: str):
    return importlib.import_module(f"statsmodels.datasets.{name}")


def _sunspots() -> np.ndarray:
    return _module("sunspots").load_pandas().data["SUNACTIVITY"].to_numpy(float)


def _nile() -> np.ndarray:
    return _module("nile").load_pandas().data["volume"].to_numpy(float)


def _elnino() -> np.ndarray:
    # 61 years x 12 months; row-major flattening is chronological
    return _module("elnino").load_pandas().data.drop(columns="YEAR").to_numpy(float).ravel()


def _co2_weekly() -> np.ndarray:
    return _module("co2").load_pandas().data["co2"].interpolate().bfill().to_numpy(float)


def _co2_monthly() -> np.ndarray:
    s = _module("co2").load_pandas().data["co2"]
    return s.resample("MS").mean().interpolate().bfill().to_numpy(float)


def _macro(column: str) -> Callable[[], np.ndarray]:
    def load() -> np.ndarray:
        x = _module("macrodata").load_pandas().data[column].to_numpy(float)
        # real GDP itself is a trend; its annualised growth rate is the stationary-looking series
        return np.diff(np.log(x)) * 400.0 if column == "realgdp" else x

    return load


def _elec_equip() -> np.ndarray:
    return _module("elec_equip").load_pandas().data.iloc[:, 0].to_numpy(float)


#: name -> (loader, statsmodels module holding its COPYRIGHT string)
SERIES: dict[str, tuple[Callable[[], np.ndarray], str]] = {
    "sunspots": (_sunspots, "sunspots"),
    "nile": (_nile, "nile"),
    "elnino": (_elnino, "elnino"),
    "co2_weekly": (_co2_weekly, "co2"),
    "co2_monthly": (_co2_monthly, "co2"),
    "macro_realgdp_growth": (_macro("realgdp"), "macrodata"),
    "macro_infl": (_macro("infl"), "macrodata"),
    "macro_unemp": (_macro("unemp"), "macrodata"),
    "macro_tbilrate": (_macro("tbilrate"), "macrodata"),
    "macro_realint": (_macro("realint"), "macrodata"),
    "elec_equip": (_elec_equip, "elec_equip"),
}

#: The default list: every series except the weekly CO2 record, whose ~2000 windows would
#: otherwise outnumber all the others together.
DEFAULT_SERIES: tuple[str, ...] = tuple(n for n in SERIES if n != "co2_weekly")


def available_series() -> tuple[str, ...]:
    """Names accepted by :func:`load_series`."""
    return tuple(SERIES)


def _check_name(name: str) -> None:
    if name not in SERIES:
        import difflib

        close = difflib.get_close_matches(str(name), list(SERIES), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown statsmodels series {name!r}.{hint} Available: {', '.join(SERIES)}.")


def load_series(name: str) -> np.ndarray:
    """The series ``name`` as a 1-D float64 array, read offline from the statsmodels wheel."""
    _check_name(name)
    x = np.asarray(SERIES[name][0](), dtype=np.float64)
    if x.ndim != 1 or not np.isfinite(x).all():  # pragma: no cover - guards a changed wheel
        raise ShapeError(f"statsmodels series {name!r} did not load as a finite 1-D array (shape {x.shape}).")
    return x


def licence(name: str) -> str:
    """The ``COPYRIGHT`` string of the statsmodels module the series comes from."""
    _check_name(name)
    return " ".join(str(getattr(_module(SERIES[name][1]), "COPYRIGHT", "")).split())


def series_windows(names: Sequence[str], history_len: int, horizon: int, stride: int = 1,
                   max_per_series: int | None = None):
    """Cut the named series into windows, standardised by their own history.

    Args:
        names: series names (see :data:`SERIES`).
        history_len: H; horizon: F.
        stride: steps between the starts of consecutive windows (1: every window).
        max_per_series: keep at most this many windows of each series (evenly spaced).

    Returns:
        ``(history [M, H], future [M, F], source [M])``: standardised windows and, for each,
        the index into ``names`` of its series. ``history`` has mean 0 and std 1 per window;
        ``future`` is scaled with the same two numbers.
    """
    if history_len < 2 or horizon < 1:
        raise ConfigError(f"need history_len >= 2 and horizon >= 1, got {history_len}, {horizon}.")
    if stride < 1:
        raise ConfigError(f"stride must be >= 1, got {stride}.")
    if isinstance(names, str):
        names = [names]
    hs, fs, src = [], [], []
    for k, name in enumerate(names):
        x = load_series(name)
        n = len(x) - history_len - horizon + 1
        if n <= 0:
            raise ConfigError(f"series {name!r} has {len(x)} values, fewer than H + F = {history_len + horizon}.")
        starts = np.arange(0, n, stride)
        if max_per_series is not None and len(starts) > max_per_series:
            starts = starts[np.linspace(0, len(starts) - 1, max_per_series).round().astype(int)]
        idx = starts[:, None] + np.arange(history_len + horizon)[None]
        w = x[idx]
        h, f = w[:, :history_len], w[:, history_len:]
        m = h.mean(axis=1, keepdims=True)
        s = h.std(axis=1, keepdims=True)
        ok = s[:, 0] > 1e-12 * max(1.0, float(np.abs(x).max()))  # a constant history cannot be standardised
        hs.append(((h - m) / np.where(s > 0, s, 1.0))[ok])
        fs.append(((f - m) / np.where(s > 0, s, 1.0))[ok])
        src.append(np.full(int(ok.sum()), k, dtype=np.int64))
    if not hs:
        raise ConfigError("series_windows needs at least one series name.")
    return np.concatenate(hs), np.concatenate(fs), np.concatenate(src)
