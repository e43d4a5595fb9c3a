"""The base class of every adversary: channel mask, optional bound, normalisation, keys."""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey
from torch import Tensor

from robustgame import keys
from robustgame._validation import check_history, read_input
from robustgame.errors import InvalidInputError, ShapeError
from robustgame.nn.mlp import _check_positive
from robustgame.nn.normalize import ChannelNormalizer

__all__ = ["AdversaryBase"]

Stats = Tensor | Sequence[float] | float | None


class AdversaryBase(TensorDictModuleBase):
    """An adversary ``history [N, H, p] -> history_adv [N, H, p]`` as a TensorDict module.

    ``history_adv = history + δ`` where the perturbation δ is produced by a network that reads
    the *normalised* history and writes a perturbation in normalised units ``z [N, H, k]``,
    one column per attacked channel (k = ``len(channel_mask)``). Then:

    * bound (optional): ``z ← b · tanh(z / b)`` so that ``|z| < b`` element-wise (b a scalar or
      one value per attacked channel, in normalised units, i.e. b·std in physical units); the
      map has slope 1 at 0, so the bound does not change the adversary's initial behaviour;
    * de-normalisation: ``δ = z · history_std`` (differences do not shift with the mean);
    * masking: only the channels in ``channel_mask`` are written; every other channel of
      ``history_adv`` is a copy of the history, bit for bit.

    At initialisation the network's last layer is zero, so δ = 0 exactly and the game starts
    from the clean forecaster.

    Args:
        history_len, in_channels: H and p.
        channel_mask: the channel indices the adversary may change (``None``: all channels).
        bound: optional bound on |δ| in normalised units (scalar or one per attacked channel).
        history_mean, history_std: per-channel statistics ``[p]`` (default 0 and 1).
        in_keys: ``[history key]``, default ``["history"]``.
        out_keys: ``[perturbed history key]``, default ``["history_adv"]``.

    Call it on a TensorDict (``adversary(td)`` writes ``history_adv`` into ``td``), with keyword
    tensors (``adversary(history=h)`` returns the perturbed history), or use :meth:`attack`.

    Subclassing: call ``super().__init__(...)``, build the network for ``self.num_attacked``
    output channels with a zero last layer, and implement :meth:`_perturb`
    ``(normalised history [N, H, p]) -> z [N, H, k]``.
    """

    #: False: a learned map applied by ``forward``. True (see
    #: :class:`~robustgame.adversaries.per_sample.PerSampleAdversary`): the adversary solves the
    #: inner maximisation per sample through ``maximize(cost_fn, tensordict)``, and GameCost calls that.
    per_sample: bool = False

    def __init__(
        self,
        history_len: int,
        in_channels: int,
        channel_mask: Sequence[int] | None = None,
        bound: float | Sequence[float] | None = None,
        *,
        history_mean: Stats = None,
        history_std: Stats = None,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
    ) -> None:
        super().__init__()
        _check_positive(history_len=history_len, in_channels=in_channels)
        self.history_len = history_len
        self.in_channels = in_channels
        channels = self._check_mask(channel_mask, in_channels)
        self.channel_mask = None if channel_mask is None else channels
        self.register_buffer("attacked", torch.tensor(channels, dtype=torch.long), persistent=False)
        self.num_attacked = len(channels)
        # attacked channels a, a+1, ..., b-1 in order (the lane change's other car): placed by slicing
        a = channels[0] if channels else 0
        self._span = (a, a + len(channels)) if list(channels) == list(range(a, a + len(channels))) else None
        self.history_norm = ChannelNormalizer(in_channels, history_mean, history_std, "history")
        if bound is None:
            self.register_buffer("bound", None)
        else:
            b = torch.as_tensor(bound, dtype=torch.float32).detach().clone().reshape(-1)
            if b.numel() == 1:
                b = b.expand(self.num_attacked).clone()
            if b.numel() != self.num_attacked:
                raise ShapeError(f"bound must be a scalar or have one entry per attacked channel "
                                 f"({self.num_attacked}), got {b.numel()}")
            if not (torch.isfinite(b).all() and (b > 0).all()):
                raise InvalidInputError(f"bound must be finite and > 0, got {b.tolist()}; pass None for no bound")
            self.register_buffer("bound", b)
        self.in_keys = [keys.HISTORY] if in_keys is None else list(in_keys)
        self.out_keys = [keys.HISTORY_ADV] if out_keys is None else list(out_keys)
        if len(self.in_keys) != 1 or len(self.out_keys) != 1:
            raise ValueError(f"an adversary reads one key and writes one key; got in_keys={self.in_keys}, "
                             f"out_keys={self.out_keys}")

    @staticmethod
    def _check_mask(channel_mask: Sequence[int] | None, p: int) -> list[int]:
        if channel_mask is None:
            return list(range(p))
        try:
            channels = [int(c) for c in channel_mask]
        except TypeError as exc:
            raise InvalidInputError(f"channel_mask must be a list of channel indices, got {channel_mask!r}") from exc
        if any(isinstance(c, bool) for c in channel_mask):
            raise InvalidInputError(f"channel_mask lists channel *indices*, not booleans: {channel_mask!r}")
        if not channels:
            raise InvalidInputError("channel_mask is empty: the adversary could change nothing; pass None for all")
        bad = [c for c in channels if not 0 <= c < p]
        if bad:
            raise InvalidInputError(f"channel_mask has indices {bad} outside 0..{p - 1} (in_channels={p})")
        if len(set(channels)) != len(channels):
            raise InvalidInputError(f"channel_mask has repeated indices: {channels}")
        return sorted(channels)

    # -- the hook -----------------------------------------------------------------------
    def _perturb(self, history: Tensor) -> Tensor:
        raise NotImplementedError(f"{type(self).__name__} must implement _perturb(history) -> z [N, H, k]")

    # -- public -------------------------------------------------------------------------
    def perturbation(self, history: Tensor) -> Tensor:
        """δ ``[N, H, k]`` in physical units, for the attacked channels only (see the class doc)."""
        self._check_history(history)
        z = self._perturb(self.history_norm.normalize(history))
        expected = (history.shape[0], self.history_len, self.num_attacked)
        if tuple(z.shape) != expected:
            raise ShapeError(f"{type(self).__name__}._perturb returned {list(z.shape)}, expected {list(expected)}")
        if self.bound is not None:
            b = self.bound.to(z.dtype)
            z = b * torch.tanh(z / b)
        std = self.history_norm.std.index_select(0, self.attacked)
        return z if self.history_norm.is_identity else z * std.to(z.dtype)

    def attack(self, history: Tensor) -> Tensor:
        """``history [N, H, p] -> history_adv [N, H, p]`` (physical units)."""
        return self.place(history, self.perturbation(history))

    def place(self, history: Tensor, delta: Tensor) -> Tensor:
        """``history [N, H, p]`` plus ``delta [N, H, k]`` on the attacked channels.

        Every other channel is an exact copy of the input (adding a zero would turn −0.0 into
        +0.0); differentiable in both arguments.
        """
        if self.channel_mask is None:
            return history + delta
        if self._span is not None:  # one slice: a third less time than index_select + index_copy
            a, b = self._span
            parts = [history[..., :a], history[..., a:b] + delta, history[..., b:]]
            return torch.cat([t for t in parts if t.shape[-1]], -1)
        return history.index_copy(-1, self.attacked, history.index_select(-1, self.attacked) + delta)

    @dispatch(auto_batch_size=False)  # also callable as module(history=tensor) -> tensor
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        history = read_input(tensordict, self.in_keys[0], self)
        tensordict.set(self.out_keys[0], self.attack(history))
        return tensordict

    def _check_history(self, history: Tensor) -> None:
        check_history(history, self.history_len, self.in_channels, self.history_norm.mean.dtype, self, "adversary")

    def extra_repr(self) -> str:
        bound = None if self.bound is None else self.bound.tolist()
        return (f"history_len={self.history_len}, in_channels={self.in_channels}, "
                f"channel_mask={self.channel_mask}, bound={bound}")
