"""The base class of every prior, what a prior knows about the data, and its named error."""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import torch
from torch import Tensor, nn

from robustgame.errors import ConfigError, ShapeError
from robustgame.nn.mlp import _check_positive

__all__ = ["PriorBase", "PriorContext", "PriorMismatchError", "as_context"]


class PriorMismatchError(ConfigError):
    """A prior does not fit the dataset (no velocity channels, no ``dt``, channels that do not map)."""


@dataclasses.dataclass(frozen=True)
class PriorContext:
    """What a prior may know about the data, taken from a dataset's ``DatasetInfo``.

    Attributes:
        dt: seconds between steps (``None``: no physical clock).
        channel_names: names of the p history channels (empty: unknown).
        future_channel_names: names of the q future channels (empty: unknown).
        ego_channels: for each future channel, the history channel it continues (``None``: unknown).
    """

    dt: float | None = None
    channel_names: tuple[str, ...] = ()
    future_channel_names: tuple[str, ...] = ()
    ego_channels: tuple[int, ...] | None = None


_FIELDS = tuple(f.name for f in dataclasses.fields(PriorContext))


def as_context(info: Any) -> PriorContext:
    """A :class:`PriorContext` from a ``DatasetInfo``, a mapping with some of its fields, or ``None``.

    Fields of ``DatasetInfo`` that a prior does not use (sizes, adversary channels) are ignored.
    """
    if info is None:
        return PriorContext()
    if isinstance(info, PriorContext):
        return info
    if dataclasses.is_dataclass(info):
        info = dataclasses.asdict(info)
    if not isinstance(info, Mapping):
        raise ConfigError(f"dataset_info must be a DatasetInfo, a mapping with keys {list(_FIELDS)}, or None; "
                          f"got {type(info).__name__}")
    known = {"history_len", "in_channels", "horizon", "out_channels", "state_dim", "adversary_channels"}
    unknown = sorted(set(info) - set(_FIELDS) - known)
    if unknown:
        raise ConfigError(f"unknown key(s) {unknown} in dataset_info; a prior reads {list(_FIELDS)}")
    dt = info.get("dt")
    ego = info.get("ego_channels")
    return PriorContext(
        dt=None if dt is None else float(dt),
        channel_names=tuple(str(n) for n in info.get("channel_names") or ()),
        future_channel_names=tuple(str(n) for n in info.get("future_channel_names") or ()),
        ego_channels=None if ego is None else tuple(int(c) for c in ego),
    )


class PriorBase(nn.Module):
    """A fixed forecast from the history: ``history [N, H, p] -> prior [N, F, q]`` (physical units).

    A prior has no trainable parameters; it is a module so that its constants follow
    ``.to(dtype/device)``. It is differentiable in the history (the adversary's gradient flows
    through it).

    Args:
        history_len, in_channels, horizon, out_channels: H, p, F, q.
        dataset_info: the dataset's ``DatasetInfo`` (or a mapping of ``dt``, ``channel_names``,
            ``future_channel_names``, ``ego_channels``), see :class:`PriorContext`.

    Subclassing: call ``super().__init__(...)``, check in ``__init__`` that the data fit (raise
    :class:`PriorMismatchError` if not), and implement :meth:`_prior`.
    """

    def __init__(self, history_len: int, in_channels: int, horizon: int, out_channels: int, *,
                 dataset_info: Any = None) -> None:
        super().__init__()
        _check_positive(history_len=history_len, in_channels=in_channels, horizon=horizon, out_channels=out_channels)
        self.history_len, self.in_channels = history_len, in_channels
        self.horizon, self.out_channels = horizon, out_channels
        self.context = as_context(dataset_info)
        c = self.context
        if c.channel_names and len(c.channel_names) != in_channels:
            raise PriorMismatchError(f"{type(self).__name__}: dataset_info names {len(c.channel_names)} history "
                                     f"channels {list(c.channel_names)}, but in_channels = {in_channels}")
        if c.future_channel_names and len(c.future_channel_names) != out_channels:
            raise PriorMismatchError(f"{type(self).__name__}: dataset_info names {len(c.future_channel_names)} "
                                     f"future channels, but out_channels = {out_channels}")

    # -- the hook -----------------------------------------------------------------------
    def _prior(self, history: Tensor) -> Tensor:
        raise NotImplementedError(f"{type(self).__name__} must implement _prior(history) -> [N, F, q]")

    def _check_history(self, history: Tensor) -> None:
        H, p = self.history_len, self.in_channels
        if history.ndim != 3 or tuple(history.shape[1:]) != (H, p):
            raise ShapeError(f"{type(self).__name__} expects history [N, H, p] = [N, {H}, {p}], "
                             f"got {list(history.shape)}")

    # -- public -------------------------------------------------------------------------
    def forward(self, history: Tensor) -> Tensor:
        """``history [N, H, p]`` -> ``prior [N, F, q]``, both in physical units."""
        self._check_history(history)
        out = self._prior(history)
        expected = (history.shape[0], self.horizon, self.out_channels)
        if tuple(out.shape) != expected:
            raise ShapeError(f"{type(self).__name__}._prior returned {list(out.shape)}, expected {list(expected)}")
        return out

    def frame(self, history: Tensor) -> Tensor:
        """``history [N, H, p]`` -> ``[N, H, p]``: the history as this prior explains it, each
        step as the prior, standing at the last step, would have it (physical units).

        ``history − frame(history)`` is what the prior leaves unexplained: a ``residual``
        forecaster with ``inputs="relative"`` feeds that to its network, so that what the prior
        accounts for (a level, a trend, a speed) does not reach it, and a shift the prior
        handles exactly is not an extrapolation for the network. A prior without a frame raises
        :class:`PriorMismatchError`; a subclass adds one by overriding :meth:`_frame`.
        """
        self._check_history(history)
        return self._frame(history)

    def _frame(self, history: Tensor) -> Tensor:
        raise PriorMismatchError(f"the {type(self).__name__} prior defines no frame of reference for the history, "
                                 f"so a residual forecaster cannot take relative inputs with it; use "
                                 f"inputs='absolute', or implement {type(self).__name__}._frame")

    def source_channels(self) -> list[int]:
        """For each future channel, the history channel it continues.

        From ``ego_channels``; else by matching future to history channel names; else the
        identity when p = q. Raises :class:`PriorMismatchError` when none applies.
        """
        c, p, q = self.context, self.in_channels, self.out_channels
        name = type(self).__name__
        if c.ego_channels is not None:
            src = list(c.ego_channels)
            if len(src) != q or any(not 0 <= s < p for s in src):
                raise PriorMismatchError(f"{name}: ego_channels {src} must name one history channel in [0, {p}) "
                                         f"for each of the q = {q} future channels")
            return src
        if c.future_channel_names and c.channel_names:
            missing = [n for n in c.future_channel_names if n not in c.channel_names]
            if missing:
                raise PriorMismatchError(f"{name}: future channels {missing} are not history channels "
                                         f"{list(c.channel_names)}; pass ego_channels in dataset_info")
            return [c.channel_names.index(n) for n in c.future_channel_names]
        if p == q:
            return list(range(q))
        raise PriorMismatchError(f"{name}: the history has p = {p} channels and the future q = {q}, and nothing "
                                 f"says which history channel each future channel continues; pass dataset_info "
                                 f"with ego_channels (or channel names)")

    def register_channels(self, name: str, channels: list[int]) -> None:
        """Keep history channel indices as a (non-persistent) long buffer, so that selecting them
        with ``index_select`` on a GPU needs no host-to-device copy per call."""
        self.register_buffer(name, torch.tensor(channels, dtype=torch.long), persistent=False)

    def future_names(self) -> list[str]:
        """Names of the q future channels (from the context, else those of their source channels)."""
        c = self.context
        if c.future_channel_names:
            return list(c.future_channel_names)
        if c.channel_names:
            return [c.channel_names[s] for s in self.source_channels()]
        return []

    def extra_repr(self) -> str:
        return (f"history_len={self.history_len}, in_channels={self.in_channels}, horizon={self.horizon}, "
                f"out_channels={self.out_channels}")

