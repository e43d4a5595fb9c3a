"""Per-sample adversaries: the inner maximisation solved for each sample, not learned (design §6).

A network adversary is one map ``history -> history_adv`` trained across samples; a
per-sample adversary instead solves, for every sample i on its own,

    δ_i* = argmax_{δ ∈ S} 𝒥_i(history_i + δ),   S = {|δ_{t,c}| ≤ b_c·σ_c on the attacked channels, 0 elsewhere}

with 𝒥_i the per-sample game cost (the −λa‖δ/σ_H‖² penalty included) and b in normalised
units. It holds no trainable parameters. :class:`~robustgame.costs.GameCost` recognises it by
its ``per_sample`` flag, calls :meth:`PerSampleAdversary.maximize` with its own per-sample
total, and evaluates 𝒥 at δ* held fixed (Danskin: the forecaster's gradient is the gradient
at the maximiser).
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

from robustgame import keys
from robustgame._validation import read_input
from robustgame.adversaries.base import AdversaryBase, Stats
from robustgame.errors import InvalidInputError, ShapeError, SolverFailedError

__all__ = ["PerSampleAdversary", "CostFn", "Objective"]

#: ``cost_fn(history_adv [N, H, p]) -> 𝒥_i [N]``; sample i's value must depend on row i only.
CostFn = Callable[[Tensor], Tensor]
#: the same cost as a function of the normalised perturbation ``z [N, H, k] -> [N]`` (or of
#: R stacked copies ``[R·N, H, k] -> [R·N]`` where ``maximize`` was told the cost takes them).
Objective = Callable[[Tensor], Tensor]


class PerSampleAdversary(AdversaryBase):
    """Base of the adversaries that maximise 𝒥 per sample inside the box S (see the module doc).

    Args:
        history_len, in_channels, channel_mask, history_mean, history_std, in_keys, out_keys:
            as for :class:`~robustgame.adversaries.base.AdversaryBase`.
        bound: b, required: the box's half-width in normalised units (a scalar or one per
            attacked channel), so |δ| ≤ b·history_std. Without a box the best response to a
            forecaster that moves one-for-one with its input need not exist.

    Use :meth:`maximize` (``GameCost`` does). Calling the module on a TensorDict is an error:
    the attack needs the cost it maximises, which a ``TensorDictSequential`` cannot give it.

    Subclassing: implement :meth:`_maximize` ``(objective, zeros, rows, stacked) -> z [N, H, k]``,
    a point of the box (``|z| ≤ self.box``) with ``z = 0`` on the rows where ``rows`` is False;
    with ``stacked`` the objective also takes R stacked copies of the batch (``[R·N, H, k]``).
    """

    per_sample = True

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
        if bound is None:
            raise InvalidInputError(
                f"{type(self).__name__} needs a bound (the box |δ| ≤ bound·history_std it searches, in "
                f"normalised units, e.g. bound=0.3): without one the per-sample best response may not exist")
        super().__init__(history_len, in_channels, channel_mask, bound, history_mean=history_mean,
                         history_std=history_std, in_keys=in_keys, out_keys=out_keys)

    # -- the box ------------------------------------------------------------------------
    def box(self, like: Tensor) -> Tensor:
        """The half-widths b ``[k]`` (normalised units) in ``like``'s dtype and device."""
        return self.bound.to(dtype=like.dtype, device=like.device)

    def compose(self, history: Tensor, z: Tensor, rows: Tensor | None = None) -> Tensor:
        """``history [N, H, p]`` plus ``z [N, H, k]`` (normalised) on the attacked channels.

        Channels outside the mask, and rows where ``rows [N]`` is False, are exact copies of
        the history (bit for bit); differentiable in z.
        """
        std = self.history_norm.std.index_select(0, self.attacked).to(z)
        delta = z if self.history_norm.is_identity else z * std
        adv = self.place(history, delta)
        if rows is not None and not bool(rows.all()):
            adv = torch.where(rows.reshape(-1, 1, 1), adv, history)
        return adv

    def to_z(self, history: Tensor, history_adv: Tensor) -> Tensor:
        """The normalised perturbation ``z [N, H, k]`` of ``history_adv`` (inverse of :meth:`compose`)."""
        delta = (history_adv - history).index_select(-1, self.attacked)
        std = self.history_norm.std.index_select(0, self.attacked).to(delta)
        return delta if self.history_norm.is_identity else delta / std

    # -- the attack -----------------------------------------------------------------------
    def rows(self, tensordict: TensorDictBase, n: int, device: torch.device) -> Tensor:
        """``adv_mask [N]`` (bool) of ``tensordict``, all True where it is absent."""
        mask = tensordict.get(keys.ADV_MASK, None)
        if mask is None:
            return torch.ones(n, dtype=torch.bool, device=device)
        if mask.dtype != torch.bool or tuple(mask.shape) != (n,):
            raise ShapeError(f"{keys.ADV_MASK!r} must be a bool tensor [N] = [{n}], got {mask.dtype} "
                             f"{list(mask.shape)}")
        return mask

    def maximize(self, cost_fn: CostFn, tensordict: TensorDictBase, *, stacked: bool = False) -> Tensor:
        """The per-sample best response ``history_adv [N, H, p]`` (detached) to ``cost_fn``.

        Args:
            cost_fn: ``history_adv [N, H, p] -> 𝒥_i [N]``, the cost the attack maximises;
                row i must depend on row i of its input only (no batch statistics).
            tensordict: holds the history under ``in_keys[0]`` and, optionally, ``adv_mask [N]``
                (rows where it is False get δ = 0 exactly).
            stacked: ``cost_fn`` also scores R stacked copies of the batch
                (``[R·N, H, p] -> [R·N]``, row r·N + i is copy r of sample i), so the attack may
                evaluate several starts in one call (PGD's restarts: fewer, larger passes, the
                same numbers). :class:`~robustgame.costs.GameCost`'s cost does.

        Gradients are taken with ``torch.autograd.grad`` with respect to the perturbation only
        (one backward of ``𝒥.sum()`` gives every sample's), so no parameter's ``.grad`` is
        touched; it runs with gradients enabled also under ``torch.no_grad()``.
        """
        history = read_input(tensordict, self.in_keys[0], self).detach()
        self._check_history(history)
        rows = self.rows(tensordict, history.shape[0], history.device)
        n, shape = history.shape[0], (history.shape[0], self.history_len, self.num_attacked)

        copies: dict[int, tuple[Tensor, Tensor]] = {1: (history, rows)}

        def objective(z: Tensor) -> Tensor:
            reps = z.shape[0] // n if n else 1
            if reps not in copies:
                copies[reps] = (history.repeat(reps, 1, 1), rows.repeat(reps))
            h, r = copies[reps]
            value = cost_fn(self.compose(h, z, r))
            if not isinstance(value, Tensor) or tuple(value.shape) != (reps * n,):
                got = list(value.shape) if isinstance(value, Tensor) else type(value).__name__
                raise ShapeError(f"cost_fn must return the per-sample cost [N] = [{reps * n}], got {got}")
            return value

        with torch.enable_grad():
            z = self._maximize(objective, history.new_zeros(shape), rows, stacked=stacked)
        return self.compose(history, z.detach(), rows).detach()

    def _maximize(self, objective: Objective, zeros: Tensor, rows: Tensor, stacked: bool = False) -> Tensor:
        raise NotImplementedError(f"{type(self).__name__} must implement _maximize(objective, zeros, rows, "
                                  f"stacked=False) -> z")

    @staticmethod
    def _best_found(who: str, best_z: Tensor, best_v: Tensor, rows: Tensor, live: Tensor) -> Tensor:
        """The best perturbation found per row ``[N, H, p]`` (zero off the attacked rows and
        channels), once every attacked row's best value ``best_v`` ``[N]`` is finite.

        Raises:
            SolverFailedError: naming the rows where the cost was nowhere finite.
        """
        bad = (~torch.isfinite(best_v) & rows).nonzero().flatten()
        if bad.numel():
            raise SolverFailedError(f"{who}: the cost is not finite anywhere it looked for rows "
                                    f"{bad[:10].tolist()}; check the inputs, or lower the bound")
        return best_z * live

    @staticmethod
    def value_and_grad(objective: Objective, z: Tensor) -> tuple[Tensor, Tensor]:
        """𝒥 ``[N]`` at z (detached) and ∂𝒥_i/∂z_i ``[N, H, k]`` from one backward of the sum."""
        z = z.detach().requires_grad_(True)
        value = objective(z)
        if not value.requires_grad:  # the cost does not depend on the history here
            return value.detach(), torch.zeros_like(z)
        (grad,) = torch.autograd.grad(value.sum(), [z], allow_unused=True, materialize_grads=True)
        return value.detach(), grad.detach()

    # -- a TensorDict module only through GameCost ------------------------------------------
    def _no_cost(self, *_args, **_kwargs):
        raise InvalidInputError(
            f"{type(self).__name__} maximises the game cost per sample, so it needs that cost: use it as "
            f"GameCost(forecaster, adversary, controller, ...)'s adversary, or call "
            f"adversary.maximize(cost_fn, tensordict); it cannot run alone in a TensorDictSequential")

    perturbation = attack = _perturb = _no_cost

    def forward(self, tensordict: TensorDictBase, *args, **kwargs) -> TensorDictBase:
        self._no_cost()
        return tensordict
