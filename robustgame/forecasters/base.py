"""The base class of every forecaster: sizes, normalisation buffers, keys and shape checks."""

from __future__ import annotations

import warnings
from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey, unravel_key
from torch import Tensor

from robustgame import keys
from robustgame._validation import check_history, read_input
from robustgame.errors import CompositionWarning, ShapeError
from robustgame.nn.mlp import _check_positive
from robustgame.nn.normalize import ChannelNormalizer

__all__ = ["ForecasterBase"]

Stats = Tensor | Sequence[float] | float | None


class ForecasterBase(TensorDictModuleBase):
    """A forecaster ``history [N, H, p] -> forecast [N, F, q]`` as a TensorDict module.

    Data outside the module is in physical units. If per-channel statistics are given, the
    history is normalised before the network and the network's output is de-normalised
    (``forecast = net(norm(history)) · future_std + future_mean``); the statistics are buffers,
    so they are saved and loaded with ``state_dict``.

    Args:
        history_len, in_channels: H and p.
        horizon, out_channels: F and q.
        history_mean, history_std: ``[p]`` (or a scalar); default 0 and 1.
        future_mean, future_std: ``[q]`` (or a scalar); default 0 and 1.
        in_keys: ``[history key]``, default ``["history"]`` (the game feeds the perturbed
            history under this key). After an adversary in a ``TensorDictSequential``, make it
            with ``in_keys=[keys.HISTORY_ADV]`` so that it reads what the adversary wrote: run on
            an input that holds a ``history_adv`` different from its ``history``, a forecaster
            reading ``history`` warns (:class:`~robustgame.errors.CompositionWarning`), since
            its forecast is then the clean one.
        out_keys: ``[forecast key]``, default ``["forecast"]``.

    Call it on a TensorDict (``forecaster(td)`` writes the forecast into ``td``), with keyword
    tensors (``forecaster(history=h)`` returns the forecast), or on a tensor with :meth:`predict`.

    Subclassing: call ``super().__init__(...)`` with the sizes, build the network, and implement
    :meth:`_forecast` ``(normalised history [N, H, p]) -> normalised forecast [N, F, q]``.
    Everything else (keys, checks, normalisation) is shared.
    """

    def __init__(
        self,
        history_len: int,
        in_channels: int,
        horizon: int,
        out_channels: int,
        *,
        history_mean: Stats = None,
        history_std: Stats = None,
        future_mean: Stats = None,
        future_std: Stats = None,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
    ) -> None:
        super().__init__()
        _check_positive(history_len=history_len, in_channels=in_channels, horizon=horizon, out_channels=out_channels)
        self.history_len = history_len
        self.in_channels = in_channels
        self.horizon = horizon
        self.out_channels = out_channels
        self.history_norm = ChannelNormalizer(in_channels, history_mean, history_std, "history")
        self.future_norm = ChannelNormalizer(out_channels, future_mean, future_std, "future")
        self.in_keys = [keys.HISTORY] if in_keys is None else list(in_keys)
        self.out_keys = [keys.FORECAST] if out_keys is None else list(out_keys)
        if len(self.in_keys) != 1 or len(self.out_keys) != 1:
            raise ValueError(f"a forecaster reads one key and writes one key; got in_keys={self.in_keys}, "
                             f"out_keys={self.out_keys}")

    # -- the hook -----------------------------------------------------------------------
    def _forecast(self, history: Tensor) -> Tensor:
        raise NotImplementedError(f"{type(self).__name__} must implement _forecast(history) -> forecast")

    # -- public -------------------------------------------------------------------------
    def predict(self, history: Tensor) -> Tensor:
        """``history [N, H, p]`` (physical units) -> ``forecast [N, F, q]`` (physical units)."""
        self._check_history(history)
        out = self._forecast(self.history_norm.normalize(history))
        expected = (history.shape[0], self.horizon, self.out_channels)
        if tuple(out.shape) != expected:
            raise ShapeError(f"{type(self).__name__}._forecast returned {list(out.shape)}, expected "
                             f"{list(expected)} [N, F, q]")
        return self.future_norm.denormalize(out)

    @dispatch(auto_batch_size=False)  # also callable as module(history=tensor) -> tensor
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        history = read_input(tensordict, self.in_keys[0], self)
        self._check_not_bypassed(tensordict, history)
        tensordict.set(self.out_keys[0], self.predict(history))
        return tensordict

    def _check_not_bypassed(self, tensordict: TensorDictBase, history: Tensor) -> None:
        """Warn where an adversary's output sits unread beside the clean history this reads."""
        if unravel_key(self.in_keys[0]) != keys.HISTORY:
            return
        adv = tensordict.get(keys.HISTORY_ADV, None)
        if not isinstance(adv, Tensor) or adv is history or adv.shape != history.shape:
            return
        with torch.no_grad():
            if torch.equal(adv, history):
                return
        warnings.warn(
            f"{type(self).__name__} reads {keys.HISTORY!r}, but its input also holds {keys.HISTORY_ADV!r} (an "
            f"adversary's output) that differs from it: the forecast is the clean one and the adversary has no "
            f"effect. Make the forecaster with in_keys=[{keys.HISTORY_ADV!r}] (rg.make('forecaster', ..., "
            f"in_keys=['history_adv'])) to forecast from the perturbed history, or score the pair with "
            f"rg.GameCost(forecaster, adversary, controller, ...), which feeds the forecaster the perturbed history",
            CompositionWarning, stacklevel=3)

    def _check_history(self, history: Tensor) -> None:
        check_history(history, self.history_len, self.in_channels, self.history_norm.mean.dtype, self, "forecaster")

    def extra_repr(self) -> str:
        return (f"history_len={self.history_len}, in_channels={self.in_channels}, horizon={self.horizon}, "
                f"out_channels={self.out_channels}, in_keys={self.in_keys}, out_keys={self.out_keys}")
