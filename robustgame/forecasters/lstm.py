"""An LSTM forecaster: encode the history, emit all F steps from the final state at once."""

from __future__ import annotations

from torch import Tensor, nn

from robustgame.forecasters.base import ForecasterBase, Stats
from robustgame.nn.recurrent import RecurrentEncoder
from robustgame.registry import register

__all__ = ["LSTMForecaster"]


@register("forecaster", "lstm")
class LSTMForecaster(ForecasterBase):
    """LSTM over the history ``[N, H, p]``; a linear head maps the last layer's final hidden
    state to all F steps ``[N, F, q]`` (direct multi-step, no autoregressive feedback, so the
    forecast is one differentiable function of the history).

    Args:
        hidden_size: LSTM width (default 64).
        num_layers: stacked LSTM layers (default 1).
        (others: see :class:`ForecasterBase`)

    Note: on CUDA, cuDNN's LSTM has no second derivative; the equilibrium check then falls
    back to finite differences on its own.
    """

    def __init__(
        self, history_len: int, in_channels: int, horizon: int, out_channels: int, hidden_size: int = 64,
        num_layers: int = 1, *, history_mean: Stats = None, history_std: Stats = None,
        future_mean: Stats = None, future_std: Stats = None, in_keys=None, out_keys=None,
    ) -> None:
        super().__init__(history_len, in_channels, horizon, out_channels, history_mean=history_mean,
                         history_std=history_std, future_mean=future_mean, future_std=future_std,
                         in_keys=in_keys, out_keys=out_keys)
        self.encoder = RecurrentEncoder(in_channels, hidden_size, num_layers, cell="lstm")
        self.head = nn.Linear(self.encoder.out_features, horizon * out_channels)

    def _forecast(self, history: Tensor) -> Tensor:
        _, summary = self.encoder(history)
        return self.head(summary).reshape(-1, self.horizon, self.out_channels)
