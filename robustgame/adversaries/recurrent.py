"""A sequence adversary: a bidirectional GRU (or LSTM) writes a perturbation at every step."""

from __future__ import annotations

from torch import Tensor, nn

from robustgame.adversaries.base import AdversaryBase, Stats
from robustgame.nn.recurrent import RecurrentEncoder
from robustgame.registry import register

__all__ = ["RecurrentAdversary"]


@register("adversary", "recurrent")
class RecurrentAdversary(AdversaryBase):
    """A recurrent network over the normalised history; a per-step linear head (zero at
    initialisation) maps its outputs ``[N, H, D·hidden]`` to ``z [N, H, k]``. Bidirectional by
    default, because the adversary rewrites the whole window at once, so the perturbation at
    step t may depend on later steps as well.

    Args:
        hidden_size: recurrent width (default 32); num_layers (default 1).
        cell: ``"gru"`` (default) or ``"lstm"``.
        bidirectional: default True.
        (others: see :class:`AdversaryBase`)
    """

    def __init__(
        self, history_len: int, in_channels: int, channel_mask=None, bound=None, hidden_size: int = 32,
        num_layers: int = 1, cell: str = "gru", bidirectional: bool = True, *, history_mean: Stats = None,
        history_std: Stats = None, in_keys=None, out_keys=None,
    ) -> None:
        super().__init__(history_len, in_channels, channel_mask, bound, history_mean=history_mean,
                         history_std=history_std, in_keys=in_keys, out_keys=out_keys)
        self.encoder = RecurrentEncoder(in_channels, hidden_size, num_layers, cell=cell, bidirectional=bidirectional)
        self.head = nn.Linear(self.encoder.out_features, self.num_attacked)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def _perturb(self, history: Tensor) -> Tensor:
        outputs, _ = self.encoder(history)
        return self.head(outputs)
