"""A Transformer forecaster: self-attention over the history, a head that emits all F steps."""

from __future__ import annotations

from torch import Tensor, nn

from robustgame.forecasters.base import ForecasterBase, Stats
from robustgame.nn.transformer import TransformerEncoderNet
from robustgame.registry import register

__all__ = ["TransformerForecaster"]


@register("forecaster", "transformer")
class TransformerForecaster(ForecasterBase):
    """Encoder over the history ``[N, H, p]`` (input projection, sinusoidal positions,
    pre-norm encoder layers); the encoded sequence ``[N, H, d_model]`` is flattened and a linear
    head emits all F steps ``[N, F, q]``. Flattening keeps where in the window each feature
    came from, which matters for extrapolating the most recent steps.

    Args:
        d_model, nhead, num_layers, dim_feedforward: encoder sizes (defaults 32, 4, 2, 64).
        dropout: default 0, so the forecaster is deterministic (the game re-evaluates costs).
        (others: see :class:`ForecasterBase`)
    """

    def __init__(
        self, history_len: int, in_channels: int, horizon: int, out_channels: int, d_model: int = 32,
        nhead: int = 4, num_layers: int = 2, dim_feedforward: int = 64, dropout: float = 0.0, *,
        history_mean: Stats = None, history_std: Stats = None, future_mean: Stats = None,
        future_std: Stats = None, in_keys=None, out_keys=None,
    ) -> None:
        super().__init__(history_len, in_channels, horizon, out_channels, history_mean=history_mean,
                         history_std=history_std, future_mean=future_mean, future_std=future_std,
                         in_keys=in_keys, out_keys=out_keys)
        self.encoder = TransformerEncoderNet(in_channels, history_len, d_model, nhead, num_layers,
                                             dim_feedforward, dropout)
        self.head = nn.Linear(history_len * d_model, horizon * out_channels)

    def _forecast(self, history: Tensor) -> Tensor:
        return self.head(self.encoder(history).flatten(1)).reshape(-1, self.horizon, self.out_channels)
