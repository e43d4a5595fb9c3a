"""The paper's forecaster: two fully connected layers with ReLU on the flattened history."""

from __future__ import annotations

from torch import Tensor

from robustgame.forecasters.base import ForecasterBase, Stats
from robustgame.nn.mlp import MLP
from robustgame.registry import register

__all__ = ["MLPForecaster"]


@register("forecaster", "mlp")
class MLPForecaster(ForecasterBase):
    """``forecast = MLP(flatten(history))`` reshaped to ``[N, F, q]`` (paper §IV-A).

    Args:
        hidden_size: width of the hidden layer(s) (default 64).
        num_layers: linear layers (default 2: Linear → ReLU → Linear, the paper's).
        (others: see :class:`ForecasterBase`)
    """

    def __init__(
        self, history_len: int, in_channels: int, horizon: int, out_channels: int, hidden_size: int = 64,
        num_layers: int = 2, *, history_mean: Stats = None, history_std: Stats = None,
        future_mean: Stats = None, future_std: Stats = None, in_keys=None, out_keys=None,
    ) -> None:
        super().__init__(history_len, in_channels, horizon, out_channels, history_mean=history_mean,
                         history_std=history_std, future_mean=future_mean, future_std=future_std,
                         in_keys=in_keys, out_keys=out_keys)
        self.net = MLP(history_len * in_channels, horizon * out_channels, hidden_size, num_layers)

    def _forecast(self, history: Tensor) -> Tensor:
        return self.net(history.flatten(1)).reshape(-1, self.horizon, self.out_channels)
