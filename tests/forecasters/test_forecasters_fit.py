"""Each built-in forecaster learns a simple series better than the last-value forecast, and
the networks have the sizes and structure they document."""

from __future__ import annotations

import math

import pytest
import torch

from robustgame import make
from robustgame.forecasters.mlp import MLPForecaster

H, F = 16, 6


def _sines(n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """s_t = a sin(ω t + φ) + c with random a, ω, φ, c per series; history H, future F, 1 channel."""
    t = torch.arange(H + F, dtype=torch.float32)
    a = 0.5 + torch.rand(n, 1, generator=gen)
    w = 0.3 + 0.4 * torch.rand(n, 1, generator=gen)
    phi = 2 * math.pi * torch.rand(n, 1, generator=gen)
    c = torch.randn(n, 1, generator=gen)
    s = (a * torch.sin(w * t + phi) + c)[..., None]
    return s[:, :H], s[:, H:]


@pytest.mark.parametrize("name, sizes, steps", [
    ("mlp", {"hidden_size": 64}, 300),
    ("lstm", {"hidden_size": 32}, 300),
    ("transformer", {"d_model": 16, "nhead": 2, "num_layers": 1, "dim_feedforward": 32}, 300),
])
def test_fits_sines_better_than_last_value(name: str, sizes: dict, steps: int) -> None:
    gen = torch.Generator().manual_seed(1)
    h_tr, f_tr = _sines(256, gen)
    h_te, f_te = _sines(256, gen)
    mean, std = h_tr.mean().item(), h_tr.std().item()
    model = make("forecaster", name, history_len=H, in_channels=1, horizon=F, out_channels=1, **sizes,
                 history_mean=[mean], history_std=[std], future_mean=[mean], future_std=[std])
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(steps):
        opt.zero_grad()
        torch.nn.functional.mse_loss(model.predict(h_tr), f_tr).backward()
        opt.step()
    with torch.no_grad():
        mse = torch.nn.functional.mse_loss(model.predict(h_te), f_te).item()
    naive = torch.nn.functional.mse_loss(h_te[:, -1:].expand_as(f_te), f_te).item()
    # the last value is a poor forecast of an oscillation; a fitted model must do much better
    assert mse < 0.3 * naive, (name, mse, naive)


def test_mlp_is_two_linear_layers_with_relu_on_the_flat_history() -> None:
    f = MLPForecaster(history_len=5, in_channels=2, horizon=3, out_channels=1, hidden_size=11)
    layers = list(f.net.layers)
    assert [type(m).__name__ for m in layers] == ["Linear", "ReLU", "Linear"]
    assert (layers[0].in_features, layers[0].out_features, layers[2].out_features) == (10, 11, 3)
    h = torch.randn(4, 5, 2)
    W1, b1, W2, b2 = layers[0].weight, layers[0].bias, layers[2].weight, layers[2].bias
    expected = (torch.relu(h.reshape(4, 10) @ W1.T + b1) @ W2.T + b2).reshape(4, 3, 1)
    torch.testing.assert_close(f.predict(h), expected)


def test_transformer_uses_positions() -> None:
    """Permuting the history changes the forecast (an encoder without positions is permutation-
    equivariant and, after a symmetric read-out, could not tell time order)."""
    f = make("forecaster", "transformer", history_len=8, in_channels=1, horizon=2, out_channels=1)
    h = torch.randn(3, 8, 1)
    perm = torch.randperm(8)
    assert not torch.allclose(f.predict(h), f.predict(h[:, perm]))
    pe = f.encoder.positions.pe
    torch.testing.assert_close(pe[3, 0], torch.sin(torch.tensor(3.0)))
    torch.testing.assert_close(pe[3, 1], torch.cos(torch.tensor(3.0)))


def test_second_derivatives_exist() -> None:
    """Follow-the-ridge and the equilibrium check need double backward through each forecaster."""
    for name in ("mlp", "lstm", "transformer"):
        f = make("forecaster", name, history_len=6, in_channels=2, horizon=3, out_channels=1).double()
        params = list(f.parameters())
        h = torch.randn(2, 6, 2, dtype=torch.float64)
        g = torch.autograd.grad(f.predict(h).pow(2).sum(), params, create_graph=True)
        v = [torch.randn_like(p) for p in params]
        hv = torch.autograd.grad(g, params, grad_outputs=v, allow_unused=True, materialize_grads=True)
        # compare one product with central differences of gradients
        eps = 1e-6
        def grad_at(sign: float) -> list[torch.Tensor]:
            with torch.no_grad():
                for p, d in zip(params, v):
                    p.add_(d, alpha=sign * eps)
            out = torch.autograd.grad(f.predict(h).pow(2).sum(), params)
            with torch.no_grad():
                for p, d in zip(params, v):
                    p.sub_(d, alpha=sign * eps)
            return out
        gp, gm = grad_at(1.0), grad_at(-1.0)
        fd = torch.cat([((a - b) / (2 * eps)).reshape(-1) for a, b in zip(gp, gm)])
        torch.testing.assert_close(torch.cat([x.reshape(-1) for x in hv]), fd, rtol=1e-4, atol=1e-5)
