"""Per-channel affine normalisation stored as buffers (so it travels with ``state_dict``)."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

from robustgame.errors import InvalidInputError, ShapeError

__all__ = ["ChannelNormalizer"]


def _channel_vector(value: Tensor | Sequence[float] | float | None, size: int, fill: float, name: str) -> Tensor:
    if value is None:
        return torch.full((size,), fill)
    t = torch.as_tensor(value, dtype=torch.float32).detach().clone().reshape(-1)
    if t.numel() == 1 and size != 1:
        t = t.expand(size).clone()
    if t.numel() != size:
        raise ShapeError(f"{name} must have one entry per channel ({size}), got {t.numel()} entries")
    if not torch.isfinite(t).all():
        raise InvalidInputError(f"{name} contains NaN or inf: {t.tolist()}")
    return t


class ChannelNormalizer(nn.Module):
    """``normalize(x) = (x − mean) / std`` over the last dimension of ``x [..., C]``.

    With ``mean=None`` and ``std=None`` the buffers hold 0 and 1 and both maps return their
    input unchanged (no arithmetic is done), so a model without normalisation is bit-exact.

    Args:
        channels: C.
        mean, std: per-channel statistics (a scalar broadcasts); std must be > 0.
        name: used in error messages (``"history"`` or ``"future"``).
    """

    def __init__(
        self, channels: int, mean: Tensor | Sequence[float] | float | None = None,
        std: Tensor | Sequence[float] | float | None = None, name: str = "input",
    ) -> None:
        super().__init__()
        mean_t = _channel_vector(mean, channels, 0.0, f"{name}_mean")
        std_t = _channel_vector(std, channels, 1.0, f"{name}_std")
        if (std_t <= 0).any():
            bad = (std_t <= 0).nonzero().flatten().tolist()
            raise InvalidInputError(f"{name}_std must be > 0, but channel(s) {bad} have {std_t[bad].tolist()}; "
                                    f"use 1.0 for a constant channel")
        self.register_buffer("mean", mean_t)
        self.register_buffer("std", std_t)
        # cached as a Python flag (checking the buffers on every call would sync a GPU);
        # refreshed whenever a state_dict is loaded
        self._identity = self._compute_identity()
        self.register_load_state_dict_post_hook(lambda module, _keys: module._refresh())

    def _compute_identity(self) -> bool:
        return bool((self.mean == 0).all() and (self.std == 1).all())

    def _refresh(self) -> None:
        self._identity = self._compute_identity()

    @property
    def is_identity(self) -> bool:
        """Whether both maps are the identity (mean 0, std 1 on every channel)."""
        return self._identity

    def normalize(self, x: Tensor) -> Tensor:
        if self.is_identity:
            return x
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)

    def denormalize(self, x: Tensor) -> Tensor:
        if self.is_identity:
            return x
        return x * self.std.to(x.dtype) + self.mean.to(x.dtype)

    def scale(self, delta: Tensor) -> Tensor:
        """A *difference* in normalised units back to physical units (``delta · std``; the mean cancels)."""
        if self.is_identity:
            return delta
        return delta * self.std.to(delta.dtype)
