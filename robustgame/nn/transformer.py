"""A Transformer encoder over a short window, with sinusoidal positions."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn.attention import SDPBackend, sdpa_kernel

from robustgame.nn.mlp import _check_positive

__all__ = ["SinusoidalPositions", "TransformerEncoderNet"]


class SinusoidalPositions(nn.Module):
    """Adds the fixed sinusoidal position code of Vaswani et al. to ``x [N, T, d]`` (T ≤ max_len)."""

    def __init__(self, d_model: int, max_len: int) -> None:
        super().__init__()
        pos = torch.arange(max_len, dtype=torch.float32)[:, None]
        freq = torch.exp(torch.arange(0, d_model, 2, dtype=torch.float32) * (-math.log(10000.0) / d_model))
        pe = torch.zeros(max_len, d_model)
        pe[:, 0::2] = torch.sin(pos * freq)
        pe[:, 1::2] = torch.cos(pos * freq[: d_model // 2])
        # not persistent: it is a function of the sizes, not learned state
        self.register_buffer("pe", pe, persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        if x.shape[1] > self.pe.shape[0]:
            raise ValueError(f"sequence of length {x.shape[1]} is longer than max_len={self.pe.shape[0]}")
        return x + self.pe[: x.shape[1]].to(x.dtype)


class TransformerEncoderNet(nn.Module):
    """``x [N, T, in] -> encoded [N, T, d_model]``: input projection, positions, encoder layers.

    Dropout defaults to 0 so that the network is a deterministic function of its parameters
    (the game's solvers and equilibrium checks re-evaluate the same cost several times).
    """

    def __init__(
        self, in_features: int, max_len: int, d_model: int = 32, nhead: int = 4, num_layers: int = 2,
        dim_feedforward: int = 64, dropout: float = 0.0,
    ) -> None:
        super().__init__()
        _check_positive(in_features=in_features, max_len=max_len, d_model=d_model, nhead=nhead,
                        num_layers=num_layers, dim_feedforward=dim_feedforward)
        if d_model % nhead:
            raise ValueError(f"d_model={d_model} must be divisible by nhead={nhead}")
        self.proj = nn.Linear(in_features, d_model)
        self.positions = SinusoidalPositions(d_model, max_len)
        layer = nn.TransformerEncoderLayer(d_model, nhead, dim_feedforward, dropout=dropout, batch_first=True,
                                           norm_first=True)
        # enable_nested_tensor=False: the nested-tensor fast path is inference-only and not twice differentiable
        self.encoder = nn.TransformerEncoder(layer, num_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d_model)

    def forward(self, x: Tensor) -> Tensor:
        # the math attention kernel is composed of differentiable ops, so the network has
        # second derivatives (the flash/efficient kernels' backward is not differentiable,
        # which would break follow-the-ridge and the equilibrium check); windows are short
        with sdpa_kernel(SDPBackend.MATH):
            return self.norm(self.encoder(self.positions(self.proj(x))))
