"""Recurrent sequence encoders (LSTM, GRU) over ``[N, T, channels]`` inputs."""

from __future__ import annotations

from torch import Tensor, nn

from robustgame.nn.mlp import _check_positive

__all__ = ["RecurrentEncoder"]

_CELLS = {"lstm": nn.LSTM, "gru": nn.GRU}


class RecurrentEncoder(nn.Module):
    """A batch-first LSTM or GRU: ``x [N, T, in] -> (outputs [N, T, D·hidden], summary [N, D·hidden])``.

    ``summary`` is the last layer's final hidden state (both directions concatenated when
    ``bidirectional``; D = 2 then, else 1); ``outputs`` are the last layer's per-step outputs.

    Args:
        in_features: channels of the input.
        hidden_size, num_layers: size of the recurrent stack.
        cell: ``"lstm"`` or ``"gru"``.
        bidirectional: also read the sequence backwards (each step then sees the whole window).
    """

    def __init__(
        self, in_features: int, hidden_size: int = 64, num_layers: int = 1, cell: str = "lstm",
        bidirectional: bool = False,
    ) -> None:
        super().__init__()
        _check_positive(in_features=in_features, hidden_size=hidden_size, num_layers=num_layers)
        if cell not in _CELLS:
            raise ValueError(f"cell must be one of {sorted(_CELLS)}, got {cell!r}")
        self.cell = cell
        self.rnn = _CELLS[cell](in_features, hidden_size, num_layers=num_layers, batch_first=True,
                                bidirectional=bidirectional)
        self.out_features = hidden_size * (2 if bidirectional else 1)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        outputs, state = self.rnn(x)
        h = state[0] if self.cell == "lstm" else state  # h: [layers·D, N, hidden]
        d = 2 if self.rnn.bidirectional else 1
        summary = h[-d:].transpose(0, 1).reshape(x.shape[0], -1)  # last layer, all directions
        return outputs, summary
