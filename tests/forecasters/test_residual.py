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


def _galilean(h: torch.Tensor, dv: tuple[float, float], steps: torch.Tensor) -> torch.Tensor:
    """Every car of a lane-change history ``[N, H, 8]`` (ego then other, each px, py, vx, vy)
    faster by ``dv``: velocities + dv, positions + dv · t (t in seconds, ``steps [H]``)."""
    out = h.clone()
    for car in (0, 4):
        for axis in (0, 1):
            out[..., car + axis] += dv[axis] * steps
            out[..., car + 2 + axis] += dv[axis]
    return out


def test_relative_inputs_make_the_cv_residual_invariant_to_a_speed_every_car_shares() -> None:
    """With ``inputs="relative"`` and ``constant_velocity``, the network sees the history in the
    ego's moving frame: make every car faster by dv and the forecast moves exactly as the
    physics does (positions + dv·t, velocities + dv), whatever the network's weights. With
    absolute inputs the network sees the new speeds and its residual changes."""
    torch.manual_seed(0)
    dt, H, F = LANE.dt, LANE.history_len, LANE.horizon
    h = _history(5)
    dv = (7.0, -0.3)
    shifted = _galilean(h, dv, dt * torch.arange(H, dtype=torch.float32))
    t_future = dt * torch.arange(H, H + F, dtype=torch.float32)  # the future continues the clock
    expected_shift = torch.stack([dv[0] * t_future, dv[1] * t_future, torch.full((F,), dv[0]),
                                  torch.full((F,), dv[1])], -1)  # [F, 4]
    moved = {}
    for inputs in ("relative", "absolute"):
        f = make("forecaster", "residual", **SIZES, **STATS, prior="constant_velocity", dataset_info=LANE,
                 inputs=inputs, hidden_size=16)
        with torch.no_grad():
            for p in f.parameters():  # a network far from zero, so the residual matters
                p.normal_(0.0, 0.5)
            moved[inputs] = f.predict(shifted) - f.predict(h)
            assert (f.predict(h) - f.prior(h)).abs().max() > 1.0
    torch.testing.assert_close(moved["relative"], expected_shift.expand(5, -1, -1), atol=2e-4, rtol=1e-4)
    assert (moved["absolute"] - expected_shift).abs().max() > 0.1


def test_the_constant_velocity_frame_is_the_hand_computed_moving_frame() -> None:
    """Channel by channel: positions from the ego's last position rolled back at its last
    velocity, velocities from the ego's last velocity (lane change: ego px, py, vx, vy, then the
    other car's)."""
    prior = make("prior", "constant_velocity", **SIZES, dataset_info=LANE)
    h = _history(3).double()
    last = h[:, -1]
    back = LANE.dt * torch.arange(-(LANE.history_len - 1), 1, dtype=torch.float64)  # [H]
    expected = torch.empty_like(h)
    for car in (0, 4):
        for axis in (0, 1):
            expected[..., car + axis] = last[:, None, axis] + back * last[:, None, 2 + axis]
            expected[..., car + 2 + axis] = last[:, None, 2 + axis]
    torch.testing.assert_close(prior.double().frame(h), expected)
    assert torch.equal(prior.frame(h.float())[:, -1, :4], h.float()[:, -1, :4])  # the ego sits at the origin


def test_persistence_and_linear_trend_frames() -> None:
    h = torch.randn(4, 10, 2, dtype=torch.float64)
    info = {"ego_channels": [0, 1]}
    pers = make("prior", "persistence", history_len=10, in_channels=2, horizon=3, out_channels=2, dataset_info=info)
    assert torch.equal(pers.frame(h), h[:, -1:].expand(-1, 10, -1))
    # the line through the last 4 values of a history that *is* a line, extended over all 10 steps, is that line
    t = torch.arange(10, dtype=torch.float64)
    line = (1.5 - 0.25 * t)[None, :, None] + torch.tensor([0.0, 3.0], dtype=torch.float64)
    noisy = line.clone().expand(4, -1, -1).clone()
    noisy[:, :6] += torch.randn(4, 6, 2, dtype=torch.float64)  # outside the window: ignored
    trend = make("prior", "linear_trend", history_len=10, in_channels=2, horizon=3, out_channels=2, window=4,
                 dataset_info=info).double()
    torch.testing.assert_close(trend.frame(noisy), line.expand(4, -1, -1))


def test_relative_inputs_need_a_prior_with_a_frame_and_a_known_inputs_value() -> None:
    from robustgame.priors import PriorBase
    from robustgame.registry import REGISTRY, register

    @register("prior", "test_no_frame")
    class NoFrame(PriorBase):
        def _prior(self, history):
            return history[:, -1:, :4].expand(-1, self.horizon, -1)

    try:
        make("forecaster", "residual", **SIZES, prior="test_no_frame", dataset_info=LANE)  # absolute: fine
        with pytest.raises(PriorMismatchError, match=r"NoFrame prior defines no frame.*inputs='absolute'"):
            make("forecaster", "residual", **SIZES, prior="test_no_frame", dataset_info=LANE, inputs="relative")
    finally:
        REGISTRY.unregister("prior", "test_no_frame")
    with pytest.raises(ConfigError, match=r"inputs must be one of \['absolute', 'relative'\], got 'relatve'"):
        make("forecaster", "residual", **SIZES, prior="persistence", dataset_info=LANE, inputs="relatve")


def test_the_constant_velocity_frame_pairs_the_egos_channels_whatever_their_names() -> None:
    """Names outside the ``<prefix>p<axis>`` convention (``x`` with ``vx``, or a ``velocities``
    mapping): the ego's own positions still roll back at its velocity, its velocities are measured
    from their last value, and a channel that is neither holds its own last value."""
    info = {"dt": 0.5, "channel_names": ["x", "speed", "temp"], "ego_channels": [0]}
    prior = make("prior", "constant_velocity", history_len=4, in_channels=3, horizon=2, out_channels=1,
                 dataset_info=info, velocities={"x": "speed"}).double()
    h = torch.randn(2, 4, 3, dtype=torch.float64)
    last = h[:, -1]
    back = 0.5 * torch.arange(-3, 1, dtype=torch.float64)
    expected = torch.stack([last[:, None, 0] + back * last[:, None, 1], last[:, None, 1].expand(-1, 4),
                            last[:, None, 2].expand(-1, 4)], -1)
    torch.testing.assert_close(prior.frame(h), expected)
