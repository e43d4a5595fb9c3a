"""The priors: each against an independent computation (a hand-rolled rollout, numpy.polyfit), and
named errors where a prior does not fit the data."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robustgame import available, make
from robustgame.datasets.arima import ArimaDataset
from robustgame.datasets.lane_change import LaneChangeDataset
from robustgame.errors import ConfigError
from robustgame.priors import PriorMismatchError
from robustgame.testing import check_prior

#: a layout every prior fits: positions and velocities in an order no prior may assume
NAMES4 = ["vy", "px", "vx", "py"]
INFO = {"dt": 0.1, "channel_names": NAMES4, "future_channel_names": ["px", "py"], "ego_channels": [1, 3]}


def _make(name: str, H: int = 7, p: int = 4, F: int = 4, q: int = 2, **kw):
    return make("prior", name, history_len=H, in_channels=p, horizon=F, out_channels=q, **kw)


@pytest.mark.parametrize("name", available("prior"))
def test_contract(name: str) -> None:
    check_prior(name, history_len=7, in_channels=4, horizon=4, out_channels=2, dataset_info=INFO)


def test_persistence_repeats_the_last_value_of_each_source_channel() -> None:
    h = torch.randn(3, 7, 4, dtype=torch.float64)
    out = _make("persistence", dataset_info={"ego_channels": [3, 0]}).double()(h)
    for t in range(4):
        assert torch.equal(out[:, t, 0], h[:, -1, 3]) and torch.equal(out[:, t, 1], h[:, -1, 0])


@pytest.mark.parametrize("window", [2, 3, 7])
def test_linear_trend_matches_numpy_polyfit(window: int) -> None:
    h = torch.randn(4, 7, 3, dtype=torch.float64)
    out = make("prior", "linear_trend", history_len=7, in_channels=3, horizon=5, out_channels=3,
               window=window).double()(h).numpy()
    for i in range(4):
        for c in range(3):
            coef = np.polyfit(np.arange(window), h[i, -window:, c].numpy(), 1)
            np.testing.assert_allclose(out[i, :, c], np.polyval(coef, np.arange(window, window + 5)), rtol=1e-10,
                                       atol=1e-12)


def test_linear_trend_is_exact_on_a_line_and_checks_its_window() -> None:
    t = torch.arange(7, dtype=torch.float64)
    h = (2.0 - 0.5 * t)[None, :, None]
    out = make("prior", "linear_trend", history_len=7, in_channels=1, horizon=3, out_channels=1).double()(h)
    torch.testing.assert_close(out[0, :, 0], 2.0 - 0.5 * torch.arange(7, 10, dtype=torch.float64))
    for bad in (1, 8, 2.5):
        with pytest.raises(ConfigError, match="window"):
            make("prior", "linear_trend", history_len=7, in_channels=1, horizon=3, out_channels=1, window=bad)


def test_constant_velocity_reproduces_a_hand_computed_rollout() -> None:
    """Channels in a shuffled order (nothing may be hard-coded to the lane change's order)."""
    names = ["other_vx", "ego_vy", "ego_px", "other_px", "ego_vx", "ego_py", "other_py", "other_vy"]
    future = ["ego_px", "ego_py", "ego_vx", "ego_vy"]
    info = {"dt": 0.25, "channel_names": names, "future_channel_names": future}
    prior = make("prior", "constant_velocity", history_len=5, in_channels=8, horizon=6, out_channels=4,
                 dataset_info=info).double()
    h = torch.randn(3, 5, 8, dtype=torch.float64)
    out = prior(h).numpy()
    last = h[:, -1].numpy()
    px, py, vx, vy = (last[:, names.index(n)] for n in future)
    for i in range(3):
        x, y = px[i], py[i]
        for k in range(6):  # one step at a time, as a simulator would
            x, y = x + 0.25 * vx[i], y + 0.25 * vy[i]
            np.testing.assert_allclose(out[i, k], [x, y, vx[i], vy[i]], rtol=1e-12, atol=1e-12)
    assert prior.moving == ["ego_px", "ego_py"]


def test_constant_velocity_takes_the_lane_change_info_and_an_explicit_velocity_map() -> None:
    info = LaneChangeDataset(n_train=2, n_test=1, n_ood=1, progress=False).info  # nothing is generated
    prior = make("prior", "constant_velocity", history_len=info.history_len, in_channels=info.in_channels,
                 horizon=info.horizon, out_channels=info.out_channels, dataset_info=info).double()
    h = torch.zeros(1, info.history_len, info.in_channels, dtype=torch.float64)
    h[0, -1, :4] = torch.tensor([0.0, -1.0, 30.0, -2.0])
    out = prior(h)[0]
    T = info.horizon * info.dt
    torch.testing.assert_close(out[-1], torch.tensor([T * 30.0, -1.0 - T * 2.0, 30.0, -2.0], dtype=torch.float64))
    mapped = _make("constant_velocity", p=2, q=1, F=2,
                   dataset_info={"dt": 0.5, "channel_names": ["x", "speed"], "future_channel_names": ["x"]},
                   velocities={"x": "speed"}).double()
    torch.testing.assert_close(mapped(torch.tensor([[[0.0, 0.0]] * 6 + [[1.0, 4.0]]], dtype=torch.float64))[0, :, 0],
                               torch.tensor([3.0, 5.0], dtype=torch.float64))


def test_a_prior_that_does_not_fit_the_dataset_is_a_named_error() -> None:
    arima = ArimaDataset(n_train=4).info
    sizes = dict(history_len=arima.history_len, in_channels=1, horizon=arima.horizon, out_channels=1)
    with pytest.raises(PriorMismatchError, match="dt"):  # ARIMA has no physical clock
        make("prior", "constant_velocity", **sizes, dataset_info=arima)
    with pytest.raises(PriorMismatchError, match="velocity"):  # a clock, but no velocity channel
        make("prior", "constant_velocity", **sizes, dataset_info={**arima.to_dict(), "dt": 1.0})
    with pytest.raises(PriorMismatchError, match="channel names"):
        make("prior", "constant_velocity", **sizes, dataset_info={"dt": 1.0})
    with pytest.raises(PriorMismatchError, match="no dataset_info"):
        make("prior", "constant_velocity", **sizes)
    with pytest.raises(PriorMismatchError, match="ego_channels"):  # p ≠ q and no map
        _make("persistence")
    with pytest.raises(PriorMismatchError, match="names 4 history channels"):
        _make("persistence", p=3, q=3, dataset_info={"channel_names": NAMES4})
    with pytest.raises(PriorMismatchError, match="not a history channel"):
        _make("constant_velocity", dataset_info=INFO, velocities={"px": "speed"})
    with pytest.raises(ConfigError, match="unknown key"):
        _make("persistence", dataset_info={"ego_channel": [0, 1]})
    assert issubclass(PriorMismatchError, ConfigError)  # the runner reports it as a configuration error
    # and ARIMA takes the priors that need no clock
    for name in ("persistence", "linear_trend"):
        check_prior(name, **sizes, dataset_info=arima)
