"""Input checks shared by the components that read a history (forecasters and adversaries)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

from robustgame.errors import InvalidInputError, ShapeError

__all__ = ["read_input", "check_history", "all_finite"]


def read_input(tensordict: TensorDictBase, key: NestedKey, owner: object) -> Tensor:
    """``tensordict[key]``, or a ``KeyError`` that names the reader and the keys present."""
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"{type(owner).__name__} reads {key!r}, which the input TensorDict lacks; "
                       f"it has {list(tensordict.keys(include_nested=True, leaves_only=True))}")
    return value


def all_finite(t: Tensor) -> bool:
    """Whether every element of ``t`` is finite.

    One sum: a NaN or an infinity anywhere makes the sum non-finite, and summing needs no
    ``[N, ...]`` mask of booleans, which made ``isfinite(t).all()`` the costliest part of these
    checks in the game's inner loop (about 10x slower at [500, 20, 8]). Only when the sum is not
    finite (it can also overflow on finite values) are the elements tested one by one.
    """
    if t.numel() == 0 or not (t.is_floating_point() or t.is_complex()):
        return True
    if bool(torch.isfinite(t.detach().sum())):
        return True
    return bool(torch.isfinite(t).all())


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
    if not all_finite(history):
        rows = (~torch.isfinite(history)).flatten(1).any(1).nonzero().flatten()[:10].tolist()
        raise InvalidInputError(f"history contains NaN or inf (batch rows {rows}...); clean or drop them")
