"""The plugin's own tests: its forecaster keeps robustgame's forecaster contract.

Run from the plugin's folder after installing it (``pip install . && pytest tests``), or from
robustgame's repository (``tests/test_testing.py`` runs them).
"""

import torch

import robustgame as rg
import robustgame_example  # noqa: F401  (registers "gru" when the plugin is not installed)
from robustgame.testing import check_forecaster


def test_gru_keeps_the_forecaster_contract():
    assert "gru" in rg.available("forecaster")
    check_forecaster("gru", hidden=8)
    check_forecaster("gru", history_len=5, in_channels=1, horizon=3, out_channels=1, hidden=4, layers=2)


def test_gru_fits_a_ramp():
    """A ramp's continuation is learnable: the trained GRU beats the last value by far."""
    torch.manual_seed(0)
    f = rg.make("forecaster", "gru", history_len=6, in_channels=1, horizon=3, out_channels=1, hidden=16)
    slope = torch.rand(64, 1, 1) - 0.5
    t = torch.arange(9.0)[None, :, None]
    series = slope * t
    h, target = series[:, :6], series[:, 6:]
    opt = torch.optim.Adam(f.parameters(), lr=1e-2)
    for _ in range(300):
        loss = (f.predict(h) - target).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    last_value = (h[:, -1:] - target).pow(2).mean()
    assert loss.item() < 0.1 * last_value.item()
