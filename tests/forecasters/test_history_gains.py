"""history_gains against closed forms, finite differences, and what its summaries claim."""

from __future__ import annotations

import pytest
import torch

from robustgame.errors import InvalidInputError, ShapeError
from robustgame.forecasters.gains import history_gains
from robustgame.registry import make


def _line_weights(window: int, lead: int, h: int) -> torch.Tensor:
    """By hand: the least-squares line through the last ``window`` values at t = 0..k-1, its mean
    over t = k..k+lead-1 (the first ``lead`` steps ahead), as weights on the H history steps."""
    t = torch.arange(window, dtype=torch.float64)
    X = torch.stack([torch.ones_like(t), t], 1)
    ahead = torch.arange(window, window + lead, dtype=torch.float64)
    rows = torch.stack([torch.ones_like(ahead), ahead], 1) @ torch.linalg.inv(X.T @ X) @ X.T  # [lead, k]
    w = torch.zeros(h, dtype=torch.float64)
    w[h - window:] = rows.mean(0)
    return w


def test_the_gains_of_a_linear_trend_are_its_closed_form_weights():
    h, f, window, lead = 12, 6, 5, 3
    prior = make("prior", "linear_trend", history_len=h, in_channels=1, horizon=f, out_channels=1,
                 window=window).double()
    g = history_gains(prior, torch.randn(4, h, 1, dtype=torch.float64), lead=lead, recent=2)
    w = _line_weights(window, lead, h)
    torch.testing.assert_close(g.weights, w.expand(4, h))
    torch.testing.assert_close(g.total, torch.ones(4, dtype=torch.float64))  # a line through a constant is that constant
    torch.testing.assert_close(g.recent, w[-2:].sum().expand(4))
    torch.testing.assert_close(g.l1, w.abs().sum().expand(4))
    torch.testing.assert_close(g.l2, w.norm().expand(4))
    # persistence: everything rests on the last value
    last = make("prior", "persistence", history_len=h, in_channels=1, horizon=f, out_channels=1).double()
    p = history_gains(last, torch.randn(3, h, 1, dtype=torch.float64), recent=1)
    assert p.means() == pytest.approx({"total": 1.0, "recent": 1.0, "l1": 1.0, "l2": 1.0}, rel=1e-12)


def test_the_gains_of_a_network_match_central_differences_per_example():
    torch.manual_seed(0)
    f = make("forecaster", "mlp", history_len=6, in_channels=2, horizon=4, out_channels=3, hidden_size=8).double().eval()
    x = torch.randn(5, 6, 2, dtype=torch.float64)
    g = history_gains(f, x, lead=2, out_channel=1, in_channel=1, batch_size=2)  # batches split the examples
    eps = 1e-6
    fd = torch.zeros(5, 6, dtype=torch.float64)
    for step in range(6):
        up, down = x.clone(), x.clone()
        up[:, step, 1] += eps
        down[:, step, 1] -= eps
        fd[:, step] = (f.predict(up)[:, :2, 1].mean(1) - f.predict(down)[:, :2, 1].mean(1)) / (2 * eps)
    torch.testing.assert_close(g.weights, fd, rtol=1e-6, atol=1e-8)


def test_l1_is_what_a_box_attack_does_and_l2_what_independent_noise_does():
    # for a linear forecaster the first-order statements are exact: δ = b·sign(w) moves the lead
    # mean by b·l1, the most any |δ_h| ≤ b can; noise of std σ moves it with std σ·l2
    h = 10
    prior = make("prior", "linear_trend", history_len=h, in_channels=1, horizon=4, out_channels=1, window=6).double()
    x = torch.randn(1, h, 1, dtype=torch.float64)
    g = history_gains(prior, x, lead=4)
    b = 0.3
    moved = prior(x + b * g.weights.sign()[..., None])[:, :4, 0].mean() - prior(x)[:, :4, 0].mean()
    torch.testing.assert_close(moved, b * g.l1[0])
    others = prior(x + b * (2 * torch.randint(0, 2, (256, h, 1), dtype=torch.float64) - 1))[:, :4, 0].mean(1)
    assert float((others - prior(x)[:, :4, 0].mean()).abs().max()) <= float(b * g.l1[0]) + 1e-12
    gen = torch.Generator().manual_seed(1)
    noise = 0.2 * torch.randn(20000, h, 1, dtype=torch.float64, generator=gen)
    spread = (prior(x + noise)[:, :4, 0].mean(1)).std()
    assert abs(float(spread) / float(0.2 * g.l2[0]) - 1) < 0.03


@pytest.mark.parametrize("kwargs, match", [
    ({"in_channel": 1}, r"in_channel=1 is out of range .* p = 1"),
    ({"out_channel": 2}, r"out_channel=2 is out of range .* q = 1"),
    ({"lead": 0}, r"lead=0 must be between 1 and F = 4"),
    ({"recent": 9}, r"recent=9 must be between 1 and H = 8"),
])
def test_bad_arguments_are_named_errors(kwargs, match):
    prior = make("prior", "persistence", history_len=8, in_channels=1, horizon=4, out_channels=1)
    with pytest.raises(ShapeError, match=match):
        history_gains(prior, torch.zeros(2, 8, 1), **kwargs)


def test_a_bad_history_is_a_named_error():
    prior = make("prior", "persistence", history_len=8, in_channels=1, horizon=4, out_channels=1)
    with pytest.raises(ShapeError, match=r"history must be \[N, H, p\]"):
        history_gains(prior, torch.zeros(8, 1))
    bad = torch.zeros(2, 8, 1)
    bad[1, 3, 0] = float("nan")
    with pytest.raises(InvalidInputError, match="NaN or infinite"):
        history_gains(prior, bad)
