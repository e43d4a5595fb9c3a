"""A GRU forecaster: the whole recipe for a new forecaster in one file: subclass
:class:`robustgame.forecasters.base.ForecasterBase` (which handles keys, shape checks and
normalisation), build a network, implement ``_forecast`` on *normalised* tensors, and register
the class by name.
"""

from __future__ import annotations

from torch import Tensor, nn

from robustgame import register
from robustgame.forecasters.base import ForecasterBase

__all__ = ["GRUForecaster"]


@register("forecaster", "gru")
class GRUForecaster(ForecasterBase):
    """GRU over the history ``[N, H, p]``; a linear head maps the final hidden state to all
    F steps ``[N, F, q]`` at once.

    Args:
        history_len, in_channels, horizon, out_channels: H, p, F, q.
        hidden: GRU width (default 32).
        layers: stacked GRU layers (default 1).
        **kwargs: normalisation statistics and keys, as for every forecaster.
    """

    def __init__(self, history_len: int, in_channels: int, horizon: int, out_channels: int,
                 hidden: int = 32, layers: int = 1, **kwargs) -> None:
        super().__init__(history_len, in_channels, horizon, out_channels, **kwargs)
        self.gru = nn.GRU(in_channels, hidden, num_layers=layers, batch_first=True)
        self.head = nn.Linear(hidden, horizon * out_channels)

    def _forecast(self, history: Tensor) -> Tensor:
        _, h_n = self.gru(history)  # h_n: [layers, N, hidden]
        return self.head(h_n[-1]).reshape(-1, self.horizon, self.out_channels)
