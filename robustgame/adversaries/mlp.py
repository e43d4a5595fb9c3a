"""The paper's adversary: two fully connected layers with ReLU on the flattened history."""

from __future__ import annotations

from torch import Tensor

from robustgame.adversaries.base import AdversaryBase, Stats
from robustgame.nn.mlp import MLP
from robustgame.registry import register

__all__ = ["MLPAdversary"]


@register("adversary", "mlp")
class MLPAdversary(AdversaryBase):
    """``z = MLP(flatten(normalised history))`` reshaped to ``[N, H, k]`` (paper §IV-A); the
    last layer starts at zero, so δ = 0 at initialisation.

    Args:
        hidden_size: hidden width (default 64); num_layers: linear layers (default 2).
        (others: see :class:`AdversaryBase`)
    """

    def __init__(
        self, history_len: int, in_channels: int, channel_mask=None, bound=None, hidden_size: int = 64,
        num_layers: int = 2, *, history_mean: Stats = None, history_std: Stats = None, in_keys=None,
        out_keys=None,
    ) -> None:
        super().__init__(history_len, in_channels, channel_mask, bound, history_mean=history_mean,
                         history_std=history_std, in_keys=in_keys, out_keys=out_keys)
        self.net = MLP(history_len * in_channels, history_len * self.num_attacked, hidden_size, num_layers,
                       zero_last=True)

    def _perturb(self, history: Tensor) -> Tensor:
        return self.net(history.flatten(1)).reshape(-1, self.history_len, self.num_attacked)
