"""Contract of every registered forecaster (built-in or plugin): keys, shapes, normalisation, checks."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from robustgame import available, make
from robustgame.errors import InvalidInputError, ShapeError

H, P, F, Q = 7, 3, 4, 2
SIZES = dict(history_len=H, in_channels=P, horizon=F, out_channels=Q)
NAMES = available("forecaster")


def _make(name: str, **kw):
    return make("forecaster", name, **SIZES, **kw)


@pytest.mark.parametrize("name", NAMES)
def test_shapes_and_default_keys(name: str) -> None:
    f = _make(name)
    assert list(f.in_keys) == ["history"] and list(f.out_keys) == ["forecast"]
    td = TensorDict(history=torch.randn(5, H, P), batch_size=[5])
    out = f(td)
    assert out["forecast"].shape == (5, F, Q)
    assert torch.isfinite(out["forecast"]).all()


@pytest.mark.parametrize("name", NAMES)
def test_custom_keys(name: str) -> None:
    f = _make(name, in_keys=["history_adv"], out_keys=[("pred", "x")])
    td = TensorDict(history_adv=torch.randn(2, H, P), batch_size=[2])
    assert f(td)["pred", "x"].shape == (2, F, Q)


@pytest.mark.parametrize("name", NAMES)
def test_normalisation_is_the_affine_map_around_the_network(name: str) -> None:
    """With statistics, forecast = net((h − μ)/σ)·σ_F + μ_F, where net is the same module
    without statistics (same weights): checked against that independent composition."""
    hm, hs = torch.tensor([1.0, -2.0, 3.0]), torch.tensor([0.5, 2.0, 4.0])
    fm, fs = torch.tensor([10.0, -1.0]), torch.tensor([3.0, 0.1])
    plain = _make(name)
    normed = _make(name, history_mean=hm, history_std=hs, future_mean=fm, future_std=fs)
    sd = {k: v for k, v in plain.state_dict().items() if "_norm." not in k}
    normed.load_state_dict(sd, strict=False)
    h = hm + hs * torch.randn(6, H, P)
    expected = plain.predict((h - hm) / hs) * fs + fm
    torch.testing.assert_close(normed.predict(h), expected, rtol=1e-5, atol=1e-5)
    # the statistics are buffers: they travel with state_dict
    assert {"history_norm.mean", "history_norm.std", "future_norm.mean", "future_norm.std"} <= set(normed.state_dict())
    fresh = _make(name)
    fresh.load_state_dict(normed.state_dict())
    torch.testing.assert_close(fresh.predict(h), normed.predict(h))


@pytest.mark.parametrize("name", NAMES)
def test_wrong_shape_and_nan_raise(name: str) -> None:
    f = _make(name)
    with pytest.raises(ShapeError, match=r"\[N, 7, 3\]"):
        f.predict(torch.randn(2, H + 1, P))
    with pytest.raises(ShapeError):
        f.predict(torch.randn(H, P))
    bad = torch.randn(2, H, P)
    bad[1, 2, 0] = float("nan")
    with pytest.raises(InvalidInputError, match="NaN"):
        f.predict(bad)
    with pytest.raises(KeyError, match="history"):
        f(TensorDict(other=torch.randn(2, H, P), batch_size=[2]))


@pytest.mark.parametrize("name", NAMES)
def test_gradients_reach_every_parameter_and_the_input(name: str) -> None:
    f = _make(name)
    h = torch.randn(4, H, P, requires_grad=True)
    f.predict(h).pow(2).sum().backward()
    assert h.grad is not None and h.grad.abs().sum() > 0  # the adversary needs d forecast / d history
    missing = [n for n, p in f.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing


@pytest.mark.parametrize("name", NAMES)
def test_float64_and_rows_are_independent(name: str) -> None:
    f = _make(name).double()
    h = torch.randn(5, H, P, dtype=torch.float64)
    full = f.predict(h)
    torch.testing.assert_close(f.predict(h[2:3]), full[2:3])  # no mixing across the batch
    with pytest.raises(InvalidInputError, match="float32"):
        f.predict(h.float())


@pytest.mark.parametrize("name", NAMES)
def test_keyword_call_returns_the_tensor(name: str) -> None:
    f = _make(name)
    h = torch.randn(3, H, P)
    torch.testing.assert_close(f(history=h), f.predict(h))
