"""Priors that extrapolate each channel on its own: the last value, and a least-squares line."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from robustgame.errors import ConfigError
from robustgame.priors.base import PriorBase
from robustgame.registry import register

__all__ = ["Persistence", "LinearTrend", "line_fit_weights"]


@register("prior", "persistence")
class Persistence(PriorBase):
    """Every future step is the last observed value: ``prior[:, t, j] = history[:, -1, src[j]]``.

    ``src`` maps each future channel to the history channel it continues
    (:meth:`PriorBase.source_channels`: the dataset's ``ego_channels``, or the identity when p = q).
    """

    def __init__(self, history_len: int, in_channels: int, horizon: int, out_channels: int, *,
                 dataset_info: Any = None) -> None:
        super().__init__(history_len, in_channels, horizon, out_channels, dataset_info=dataset_info)
        self.register_channels("src", self.source_channels())

    def _prior(self, history: Tensor) -> Tensor:
        return history[:, -1:].index_select(-1, self.src).expand(-1, self.horizon, -1)

    def _frame(self, history: Tensor) -> Tensor:
        """Every channel's last value at every step (relative inputs: ``h − h_last``)."""
        return history[:, -1:].expand(-1, self.history_len, -1)


def line_fit_weights(window: int, offsets: Tensor, dtype: torch.dtype = torch.float64) -> Tensor:
    """``W [len(offsets), k]``: the least-squares line through k equally spaced values, evaluated
    ``offsets`` steps after the last one, is ``W @ values`` (offsets ``1..F``: the forecast;
    ``-(H-1)..0``: the history's own steps)."""
    tau = torch.arange(window, dtype=torch.float64) - (window - 1) / 2  # centred: better conditioned
    X = torch.stack([torch.ones_like(tau), tau], 1)  # [k, 2]
    ahead = (window - 1) / 2 + offsets.to(torch.float64)
    Xf = torch.stack([torch.ones_like(ahead), ahead], 1)  # [len(offsets), 2]
    return (Xf @ torch.linalg.solve(X.T @ X, X.T)).to(dtype)


@register("prior", "linear_trend")
class LinearTrend(PriorBase):
    """A least-squares line through each channel's last ``window`` values, extrapolated F steps.

    Args:
        window: k ≥ 2 steps fitted (default 5; at most H).
        (others: see :class:`PriorBase`; channels map as for ``persistence``)
    """

    def __init__(self, history_len: int, in_channels: int, horizon: int, out_channels: int, window: int = 5, *,
                 dataset_info: Any = None) -> None:
        super().__init__(history_len, in_channels, horizon, out_channels, dataset_info=dataset_info)
        if isinstance(window, bool) or not isinstance(window, int) or not 2 <= window <= history_len:
            raise ConfigError(f"linear_trend window must be an integer in [2, history_len = {history_len}] "
                              f"(two points make a line), got {window!r}")
        self.window = window
        self.register_channels("src", self.source_channels())
        # float64 until the module is cast; derived from (window, horizon), so not in the state_dict
        ahead = torch.arange(1, horizon + 1, dtype=torch.float64)  # the forecast's steps
        back = torch.arange(-(history_len - 1), 1, dtype=torch.float64)  # the history's own steps
        self.register_buffer("weights", line_fit_weights(window, ahead), persistent=False)
        self.register_buffer("frame_weights", line_fit_weights(window, back), persistent=False)

    def _prior(self, history: Tensor) -> Tensor:
        recent = history[:, -self.window:].index_select(-1, self.src)  # [N, k, q]
        return torch.einsum("fk,nkq->nfq", self.weights.to(history.dtype), recent)

    def _frame(self, history: Tensor) -> Tensor:
        """Every channel's fitted line (over its last ``window`` values) at every history step."""
        return torch.einsum("hk,nkp->nhp", self.frame_weights.to(history.dtype), history[:, -self.window:])

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, window={self.window}"
