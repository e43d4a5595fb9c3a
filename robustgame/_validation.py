"""Input checks shared by the components that read a history (forecasters and adversaries)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

from robustgame.errors import InvalidInputError, ShapeError

__all__ = ["read_input", "check_history"]


def read_input(tensordict: TensorDictBase, key: NestedKey, owner: object) -> Tensor:
    """``tensordict[key]``, or a ``KeyError`` that names the reader and the keys present."""
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"{type(owner).__name__} reads {key!r}, which the input TensorDict lacks; "
                       f"it has {list(tensordict.keys(include_nested=True, leaves_only=True))}")
    return value


def check_history(history: Tensor, history_len: int, in_channels: int, dtype: torch.dtype, owner: object,
                  role: str) -> None:
    """Raise a clear error unless ``history`` is a finite ``[N, H, p]`` tensor of ``dtype``.

    ``role`` names the component in the message ("forecaster", "adversary").
    """
    name = type(owner).__name__
    H, p = history_len, in_channels
    if history.ndim != 3 or tuple(history.shape[1:]) != (H, p):
        raise ShapeError(f"{name} expects history [N, H, p] = [N, {H}, {p}] "
                         f"(history_len={H}, in_channels={p}), got {list(history.shape)}")
    if history.dtype != dtype:
        raise InvalidInputError(f"history is {history.dtype} but the {role} is {dtype}; convert one of "
                                f"them (history.to({dtype}) or {role}.to({history.dtype}))")
    if not torch.isfinite(history).all():
        rows = (~torch.isfinite(history)).flatten(1).any(1).nonzero().flatten()[:10].tolist()
        raise InvalidInputError(f"history contains NaN or inf (batch rows {rows}...); clean or drop them")
