"""Contract of every registered adversary (built-in or plugin): shape, mask, bound, init, keys."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from robustgame import available, make
from robustgame.errors import InvalidInputError, ShapeError

H, P = 6, 4
NAMES = available("adversary")


def _make(name: str, **kw):
    return make("adversary", name, history_len=H, in_channels=P, **kw)


def _randomise(module: torch.nn.Module, scale: float = 3.0) -> None:
    """Large random weights, so the perturbation is far from its near-zero start."""
    gen = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(scale * torch.randn(p.shape, generator=gen, dtype=p.dtype))


def _history(n: int = 5) -> torch.Tensor:
    h = torch.randn(n, H, P)
    h[0, 0, 1] = -0.0  # a signed zero: a masked channel must keep its sign bit too
    h[1, 2, 1] = 1e-30
    return h


@pytest.mark.parametrize("name", NAMES)
def test_shape_keys_and_near_zero_start(name: str) -> None:
    a = _make(name)
    assert list(a.in_keys) == ["history"] and list(a.out_keys) == ["history_adv"]
    h = _history()
    out = a(TensorDict(history=h, batch_size=[5]))["history_adv"]
    assert out.shape == h.shape
    # the game starts from the clean forecaster: perturbation near zero relative to the data
    assert (out - h).abs().max() <= 1e-3 * h.abs().max()


@pytest.mark.parametrize("name", NAMES)
def test_masked_channels_are_unchanged_bit_for_bit(name: str) -> None:
    a = _make(name, channel_mask=[0, 3])
    _randomise(a)
    h = _history()
    out = a.attack(h)
    for c in (1, 2):  # not attacked
        assert torch.equal(out[..., c].view(torch.int32), h[..., c].view(torch.int32)), c
    assert not torch.equal(out[..., [0, 3]], h[..., [0, 3]])  # the attacked ones do move
    # and the mask also holds for the gradient: nothing flows from masked outputs to parameters
    params = [p for p in a.parameters() if p.requires_grad]
    g = torch.autograd.grad(out[..., [1, 2]].sum(), params, allow_unused=True, materialize_grads=True)
    assert all((x == 0).all() for x in g)


@pytest.mark.parametrize("name", NAMES)
def test_bound_holds_in_normalised_units(name: str) -> None:
    std = torch.tensor([1.0, 10.0, 0.1, 2.0])
    a = _make(name, bound=0.25, history_mean=[5.0, -1.0, 0.0, 3.0], history_std=std)
    _randomise(a, scale=10.0)
    h = torch.tensor([5.0, -1.0, 0.0, 3.0]) + std * torch.randn(64, H, P)
    delta = a.attack(h) - h
    per_channel = delta.abs().amax(dim=(0, 1))
    assert (per_channel <= 0.25 * std * (1 + 1e-5)).all(), per_channel
    assert (per_channel >= 0.2 * 0.25 * std).all()  # large weights push it towards the bound
    with pytest.raises(InvalidInputError):
        _make(name, bound=-1.0)


@pytest.mark.parametrize("name", NAMES)
def test_bad_inputs_raise(name: str) -> None:
    with pytest.raises(InvalidInputError, match="outside"):
        _make(name, channel_mask=[0, P])
    with pytest.raises(InvalidInputError, match="repeated"):
        _make(name, channel_mask=[1, 1])
    a = _make(name)
    with pytest.raises(ShapeError, match=r"\[N, 6, 4\]"):
        a.attack(torch.randn(2, H, P + 1))


@pytest.mark.parametrize("name", NAMES)
def test_gradient_reaches_the_parameters(name: str) -> None:
    """At initialisation the last layer is zero, but its gradient is not: the adversary can learn."""
    a = _make(name)
    h = torch.randn(3, H, P)
    target = torch.randn(3, H, P)
    loss = (a.attack(h) - target).pow(2).sum()
    g = torch.autograd.grad(loss, [p for p in a.parameters()], allow_unused=True, materialize_grads=True)
    assert sum(x.abs().sum() for x in g) > 0


@pytest.mark.parametrize("name", NAMES)
def test_keyword_call_returns_the_tensor(name: str) -> None:
    a = _make(name, channel_mask=[1])
    _randomise(a)
    h = torch.randn(3, H, P)
    torch.testing.assert_close(a(history=h), a.attack(h))
