"""Contract of every registered forecaster (built-in or plugin), through :func:`robustgame.testing.check_forecaster`."""

from __future__ import annotations

import pytest
import torch

from robustgame import available, make
from robustgame.forecasters.base import ForecasterBase
from robustgame.registry import spec
from robustgame.testing import check_forecaster

H, P, F, Q = 7, 3, 4, 2
SIZES = dict(history_len=H, in_channels=P, horizon=F, out_channels=Q)
NAMES = available("forecaster")
#: construction arguments beyond the sizes. p ≠ q here, so the residual's prior must be told
#: which history channel each future channel continues.
EXTRA = {"residual": {"dataset_info": {"ego_channels": [0, 2]}}}


@pytest.mark.parametrize("name", NAMES)
def test_contract(name: str) -> None:
    check_forecaster(name, **SIZES, **EXTRA.get(name, {}))


@pytest.mark.parametrize("inputs", ["absolute", "relative"])
@pytest.mark.parametrize("inner", ["mlp", "lstm", "transformer"])
@pytest.mark.parametrize("prior", ["persistence", "linear_trend"])
def test_residual_contract_on_every_inner_and_prior(inner: str, prior: str, inputs: str) -> None:
    check_forecaster("residual", **SIZES, inner=inner, prior=prior, inputs=inputs,
                     dataset_info={"ego_channels": [2, 0]})


def test_residual_contract_with_the_constant_velocity_frame() -> None:
    from robustgame.datasets.lane_change import LaneChangeDataset

    info = LaneChangeDataset(n_train=2, n_test=1, n_ood=1, progress=False).info  # info only
    check_forecaster("residual", history_len=info.history_len, in_channels=info.in_channels, horizon=info.horizon,
                     out_channels=info.out_channels, prior="constant_velocity", inputs="relative", dataset_info=info)


def _plain_network(name: str) -> bool:
    """Whether the forecaster is a network between the base class's normalisation maps."""
    factory = spec("forecaster", name).factory
    return isinstance(factory, type) and issubclass(factory, ForecasterBase) and \
        factory.predict is ForecasterBase.predict


@pytest.mark.parametrize("name", [n for n in NAMES if _plain_network(n)])
def test_normalisation_is_the_affine_map_around_the_network(name: str) -> None:
    """With statistics, forecast = net((h − μ)/σ)·σ_F + μ_F, where net is the same module
    without statistics (same weights): checked against that independent composition."""
    hm, hs = torch.tensor([1.0, -2.0, 3.0]), torch.tensor([0.5, 2.0, 4.0])
    fm, fs = torch.tensor([10.0, -1.0]), torch.tensor([3.0, 0.1])
    plain = make("forecaster", name, **SIZES)
    normed = make("forecaster", name, **SIZES, history_mean=hm, history_std=hs, future_mean=fm, future_std=fs)
    sd = {k: v for k, v in plain.state_dict().items() if "_norm." not in k}
    normed.load_state_dict(sd, strict=False)
    h = hm + hs * torch.randn(6, H, P)
    expected = plain.predict((h - hm) / hs) * fs + fm
    torch.testing.assert_close(normed.predict(h), expected, rtol=1e-5, atol=1e-5)
    assert {"history_norm.mean", "history_norm.std", "future_norm.mean", "future_norm.std"} <= set(normed.state_dict())


def test_the_plain_networks_are_checked_for_their_normalisation() -> None:
    assert {"mlp", "lstm", "transformer"} <= {n for n in NAMES if _plain_network(n)}
