"""The residual forecaster: prior + future_std · inner, starting as the prior exactly."""

from __future__ import annotations

import pytest
import torch

from robustgame import make
from robustgame.datasets.arima import ArimaDataset
from robustgame.datasets.lane_change import LaneChangeDataset
from robustgame.errors import ConfigError
from robustgame.priors import PriorMismatchError
from robustgame.testing import check_forecaster

LANE = LaneChangeDataset(n_train=2, n_test=1, n_ood=1, progress=False).info  # info only: nothing is generated
SIZES = dict(history_len=LANE.history_len, in_channels=LANE.in_channels, horizon=LANE.horizon,
             out_channels=LANE.out_channels)
STATS = dict(history_mean=torch.linspace(-3, 20, 8), history_std=torch.linspace(0.5, 5, 8),
             future_mean=torch.tensor([10.0, -2.0, 28.0, 0.0]), future_std=torch.tensor([8.0, 1.5, 3.0, 0.4]))


def _history(n: int = 6) -> torch.Tensor:
    return STATS["history_mean"] + STATS["history_std"] * torch.randn(n, LANE.history_len, LANE.in_channels)


@pytest.mark.parametrize("inner", ["mlp", "lstm", "transformer"])
@pytest.mark.parametrize("prior", ["persistence", "linear_trend", "constant_velocity"])
def test_with_a_zero_residual_it_equals_its_prior_exactly(inner: str, prior: str) -> None:
    f = make("forecaster", "residual", **SIZES, **STATS, inner=inner, prior=prior, dataset_info=LANE)
    h = _history()
    standalone = make("prior", prior, **SIZES, dataset_info=LANE)
    assert torch.equal(f.predict(h), standalone(h))


def test_the_residual_is_in_units_of_the_future_std_and_learns() -> None:
    f = make("forecaster", "residual", **SIZES, **STATS, prior="constant_velocity", dataset_info=LANE, hidden_size=16)
    h, target = _history(), _history()[:, :, :4]
    opt = torch.optim.Adam(f.parameters(), lr=1e-2)
    for _ in range(3):
        loss = (f.predict(h) - target).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        # independent composition: the prior, plus the inner network's raw output times σ_F
        raw = f.inner.net(f.inner.history_norm.normalize(h).flatten(1)).reshape(-1, LANE.horizon, 4)
        expected = f.prior(h) + raw * STATS["future_std"]
        torch.testing.assert_close(f.predict(h), expected)
        assert (f.predict(h) - f.prior(h)).abs().max() > 1e-3  # it moved off the prior


def test_dataset_info_as_a_mapping_or_dataclass_is_the_same_and_state_dict_round_trips() -> None:
    a = make("forecaster", "residual", **SIZES, **STATS, prior="constant_velocity", dataset_info=LANE)
    b = make("forecaster", "residual", **SIZES, prior="constant_velocity", dataset_info=LANE.to_dict())
    with torch.no_grad():
        for p in a.parameters():
            p.normal_()
    b.load_state_dict(a.state_dict())
    h = _history()
    torch.testing.assert_close(b.predict(h), a.predict(h))
    assert "inner.net.layers.0.weight" in a.state_dict()


def test_a_prior_that_does_not_fit_is_a_named_error_and_inner_arguments_are_checked() -> None:
    arima = ArimaDataset(n_train=4).info
    sizes = dict(history_len=arima.history_len, in_channels=1, horizon=arima.horizon, out_channels=1)
    with pytest.raises(PriorMismatchError, match="dt"):
        make("forecaster", "residual", **sizes, prior="constant_velocity", dataset_info=arima)
    with pytest.raises(ConfigError, match=r"inner forecaster 'mlp'.*'hiden_size' \(did you mean 'hidden_size'\?\)"):
        make("forecaster", "residual", **sizes, hiden_size=8)
    with pytest.raises(ConfigError, match="prior_args"):
        make("forecaster", "residual", **sizes, prior_args=[5])
    with pytest.raises(ConfigError, match="window"):
        make("forecaster", "residual", **sizes, prior="linear_trend", prior_args={"window": 99})
    check_forecaster("residual", **sizes, prior="linear_trend", prior_args={"window": 3}, dataset_info=arima)


def test_an_inner_forecaster_that_cannot_start_at_zero_is_refused() -> None:
    from robustgame import register
    from robustgame.forecasters.base import ForecasterBase
    from robustgame.registry import REGISTRY

    @register("forecaster", "_offset_test")
    class Offset(ForecasterBase):  # its output layer is not its last Linear
        def __init__(self, history_len, in_channels, horizon, out_channels, **kw):
            super().__init__(history_len, in_channels, horizon, out_channels, **kw)
            self.out = torch.nn.Linear(history_len * in_channels, horizon * out_channels)
            self.unused = torch.nn.Linear(1, 1)

        def _forecast(self, history):
            return self.out(history.flatten(1)).reshape(-1, self.horizon, self.out_channels)

    try:
        with pytest.raises(ConfigError, match="cannot start as the prior"):
            make("forecaster", "residual", history_len=3, in_channels=1, horizon=2, out_channels=1,
                 inner="_offset_test")
    finally:
        REGISTRY.unregister("forecaster", "_offset_test")


def test_the_runner_can_tell_it_wants_dataset_info() -> None:
    """The runner injects ``dataset_info`` into forecasters that name it in their signature."""
    import inspect

    from robustgame.registry import spec

    assert "dataset_info" in inspect.signature(spec("forecaster", "residual").factory).parameters
    assert "dataset_info" not in inspect.signature(spec("forecaster", "mlp").factory).parameters
