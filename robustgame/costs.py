"""The control cost J^C and the game cost 𝒥 (design §1, paper eq. (2)).

    𝒥(θf, θa) = J^C(û; x0, s_F) − J^C(u; x0, s_F) + λf ‖s_F − ŝ_F‖² − λa ‖s_H − s_H^adv‖²

with ŝ_F = f(a(s_H; θa); θf), û = π(x0, ŝ_F) the plan made on the forecast and u = π(x0, s_F)
the plan made on the truth, both scored against the truth. Every term is a per-sample *sum*
over time and channels; 𝒥 is the *mean* over the batch (the convention of
:mod:`robustgame.keys`). The forecaster minimises 𝒥, the adversary maximises it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torch import Tensor

from robustgame import keys
from robustgame._validation import read_input
from robustgame.adversaries.per_sample import PerSampleAdversary
from robustgame.controllers.base import ControllerBase
from robustgame.controllers.problem import MPCProblem
from robustgame.errors import InvalidInputError, ShapeError

__all__ = ["control_cost", "GameCost"]


def control_cost(problem: MPCProblem | ControllerBase, u: Tensor, x0: Tensor, future: Tensor) -> Tensor:
    """J^C(u; x0, s_F) ``[N]``: roll the plan u ``[N, F, m]`` out from x0 ``[N, n]`` through the
    problem's linear dynamics (the true future ``[N, F, q]`` as exogenous input) and score
    stage + terminal tracking of the true future plus control effort.

    :meth:`MPCProblem.control_cost <robustgame.controllers.problem.MPCProblem.control_cost>` (the
    condensed form), of the problem itself or of a controller's ``problem``; given a controller
    whose class defines its own ``control_cost``, that is used instead.
    """
    if isinstance(problem, ControllerBase):
        if type(problem).control_cost is not ControllerBase.control_cost:  # a controller's own J^C
            return problem.control_cost(u, x0, future)
        problem = problem.problem
    return problem.control_cost(u, x0, future)


def _weighted_sq_norm(diff: Tensor, scale: Tensor | None) -> Tensor:
    """Per-sample Σ_{t,c} (diff / scale_c)² for diff ``[N, T, c]``."""
    if scale is not None:
        diff = diff / scale.to(diff)
    return diff.pow(2).flatten(1).sum(dim=1)


def _with(tensordict: TensorDictBase, key: NestedKey, value: Tensor) -> TensorDictBase:
    """A shallow copy of ``tensordict`` with ``key`` set to ``value``; the input is not modified
    (for a nested key the sub-TensorDicts on its path are copied too, as they would be shared)."""
    out = tensordict.clone(recurse=False)
    key = unravel_key(key)
    if isinstance(key, tuple):
        parent: TensorDictBase = out
        for part in key[:-1]:
            child = parent.get(part, None)
            if child is None:
                break
            child = child.clone(recurse=False)
            parent.set(part, child)
            parent = child
    out.set(key, value)
    return out


class GameCost(TensorDictModuleBase):
    """The game cost 𝒥 as a TensorDict loss module in torchrl's conventions; each term is written
    under its own key.

    Args:
        forecaster: a TensorDict module that writes the forecast under ``out_keys[0]``. It is
            run on a shallow copy of the input in which the key it reads its history from holds
            the *perturbed* history: its adversary's out-key (``"history_adv"``) if it reads that,
            else the loss's history key (``"history"``), else its only in-key. So one forecaster
            serves clean and attacked inputs, and a forecaster made with
            ``in_keys=["history_adv"]`` gives the same forecast here as in
            ``TensorDictSequential(adversary, forecaster)``.
        adversary: what produces s_H^adv:

            * ``None``: no attack, s_H^adv = s_H (evaluation on clean data);
            * a TensorDict module (a network adversary such as ``"mlp"``): s_H^adv is its output
              ``out_keys[0]``, differentiable in its parameters;
            * a per-sample adversary (``adversary.per_sample`` is True, such as ``"pgd"``):
              ``adversary.maximize(cost_fn, input)`` with ``cost_fn`` this loss's own per-sample
              total 𝒥_i, the result then held fixed (detached): by Danskin's theorem the
              forecaster's gradient of max_δ 𝒥 is its gradient at the maximiser δ*;
            * ``"precomputed"`` (:attr:`PRECOMPUTED`): s_H^adv is read from the input's
              ``history_adv`` entry (a test set perturbed once, scored for every forecaster).

            Whatever the adversary, rows whose optional ``adv_mask`` ``[N]`` (bool) entry is False
            are left clean (s_H^adv = s_H exactly, no penalty); a per-sample adversary is run
            on the other rows only.
        controller: a :class:`~robustgame.controllers.base.ControllerBase`.
        lambda_f, lambda_a: the weights λf and λa.
        history_scale, future_scale: optional per-channel scales ``[p]`` and ``[q]``: the two
            norms are taken of ``diff / scale`` (use the data's standard deviations so that
            channels in different units weigh alike). Default: no scaling.

    Returns a new TensorDict with ``batch_size=[]`` (as torchrl's losses do, since 𝒥 is a
    scalar) holding ``history_adv`` and ``forecast`` and (``[N]`` unless noted): ``("game", "control_forecast_plan")`` J^C(û),
    ``("game", "control_true_plan")`` J^C(u), ``("game", "regret")`` their difference,
    ``("game", "forecast_penalty")`` λf‖s_F − ŝ_F‖², ``("game", "perturbation_penalty")``
    −λa‖s_H − s_H^adv‖² (signed as in 𝒥), ``("game", "total")``, and the batch mean []
    ``"loss_game"``: the only ``loss_*`` entry, at the top level, so torchrl's habit
    ``sum(v for k, v in out.items() if k.startswith("loss"))`` is 𝒥 itself (the terms stay
    under ``"game"``). If the input already holds ``("game", "control_true_plan")`` it is reused:
    the truth's plan does not depend on either player, so a training loop may compute it once.

    As torchrl's losses do, it declares its keys in :class:`_AcceptedKeys` (renamed with
    :meth:`set_keys`, read back from :attr:`tensor_keys`) and lists ``in_keys`` and ``out_keys``.
    It is not a subclass of :class:`torchrl.objectives.LossModule`: importing
    ``torchrl.objectives`` imports Ray where it is installed (every ``import robustgame`` would
    then pay for it, and only a sweep needs Ray), and ``LossModule.named_parameters`` drops the
    ``remove_duplicate`` argument that ``torch.func.functional_call`` passes; it has no target
    networks or value estimator, the parts of LossModule a game cost would use.

    Example::

        >>> loss = GameCost(forecaster, adversary, controller, lambda_f=2.0, lambda_a=2.0)
        >>> out = loss(batch)
        >>> out["loss_game"].backward()
    """

    #: the ``adversary`` argument that reads s_H^adv from the input's ``history_adv`` entry
    PRECOMPUTED = "precomputed"

    #: Let a per-sample adversary's restarts ascend together, as one batch of R stacked copies
    #: (fewer, larger passes: the attack's wall time about two thirds at R = 2). Every step is per
    #: row, so the result is the same up to the controller's own batch dependence: ``mpc_native``'s
    #: float64 solution moves by ~1e-14 with its batch-mates, which float32 rounds away but 300
    #: float64 ascent steps amplify (the equilibrium phase's check therefore turns it off).
    #: False: restarts one after another.
    stack_restarts: bool = True

    @dataclass
    class _AcceptedKeys:
        """Keys the loss reads and writes; rename with :meth:`set_keys`.

        Attributes:
            history, future, x0: dataset entries.
            history_adv: the perturbed history (written; read in ``"precomputed"`` mode).
            adv_mask: optional rows ``[N]`` (bool) the adversary may perturb.
            forecast: the forecaster's output.
            forecast_plan_cost, true_plan_cost, regret, forecast_penalty,
            perturbation_penalty, total: per-sample terms.
            loss: the scalar 𝒥 (``"loss_game"``, a top-level ``loss_*`` entry).
        """

        history: NestedKey = keys.HISTORY
        future: NestedKey = keys.FUTURE
        x0: NestedKey = keys.X0
        history_adv: NestedKey = keys.HISTORY_ADV
        adv_mask: NestedKey = keys.ADV_MASK
        forecast: NestedKey = keys.FORECAST
        forecast_plan_cost: NestedKey = keys.COST_FORECAST_PLAN
        true_plan_cost: NestedKey = keys.COST_TRUE_PLAN
        regret: NestedKey = keys.REGRET
        forecast_penalty: NestedKey = keys.FORECAST_PENALTY
        perturbation_penalty: NestedKey = keys.PERTURBATION_PENALTY
        total: NestedKey = keys.GAME_COST
        loss: NestedKey = keys.LOSS_GAME

    def __init__(
        self,
        forecaster: TensorDictModuleBase,
        adversary: TensorDictModuleBase | str | None,
        controller: ControllerBase,
        lambda_f: float,
        lambda_a: float,
        *,
        history_scale: Tensor | Sequence[float] | None = None,
        future_scale: Tensor | Sequence[float] | None = None,
    ) -> None:
        super().__init__()
        if lambda_f < 0 or lambda_a < 0:
            raise ValueError(f"lambda_f and lambda_a must be ≥ 0, got {lambda_f} and {lambda_a}")
        if isinstance(adversary, str) and adversary != self.PRECOMPUTED:
            raise InvalidInputError(f"adversary must be a module, None or {self.PRECOMPUTED!r}, got {adversary!r}")
        if getattr(adversary, "per_sample", False) is True and not callable(getattr(adversary, "maximize", None)):
            raise InvalidInputError(f"{type(adversary).__name__} declares per_sample = True but has no "
                                    f"maximize(cost_fn, tensordict) method")
        self.forecaster = forecaster
        self.adversary = adversary
        self.controller = controller
        self.lambda_f = float(lambda_f)
        self.lambda_a = float(lambda_a)
        self.history_scale = None if history_scale is None else torch.as_tensor(history_scale, dtype=torch.float64)
        self.future_scale = None if future_scale is None else torch.as_tensor(future_scale, dtype=torch.float64)
        self._tensor_keys = self._AcceptedKeys()
        self._set_in_keys()

    # -- the adversary's kind ------------------------------------------------------------
    @property
    def precomputed(self) -> bool:
        """True in ``"precomputed"`` mode."""
        return isinstance(self.adversary, str)

    @property
    def per_sample(self) -> bool:
        """True if the adversary maximises 𝒥 per sample (its ``per_sample`` flag)."""
        return not self.precomputed and getattr(self.adversary, "per_sample", False) is True

    # -- keys -------------------------------------------------------------------------
    @property
    def tensor_keys(self) -> "_AcceptedKeys":
        """The keys in use (torchrl's name for them)."""
        return self._tensor_keys

    @property
    def _keys(self) -> "_AcceptedKeys":
        return self._tensor_keys

    def set_keys(self, **renames: NestedKey | None) -> None:
        """Rename keys (``None`` restores a default); unknown names raise with the valid ones."""
        fields = [f.name for f in dataclasses.fields(self._AcceptedKeys)]
        from robustgame.registry import check_config_keys

        check_config_keys(renames, fields, "GameCost.set_keys")
        loss = renames.get("loss")
        if loss is not None and not isinstance(unravel_key(loss), str):
            raise InvalidInputError(f"GameCost.set_keys(loss={loss!r}): the scalar 𝒥 sits at the top level (a nested "
                                    f"key would put a TensorDict among the loss entries that torchrl sums); name it "
                                    f"e.g. 'loss_game'")
        defaults = self._AcceptedKeys()
        for name, value in renames.items():
            setattr(self._tensor_keys, name, getattr(defaults, name) if value is None else value)
        self._set_in_keys()

    def forecaster_history_key(self) -> NestedKey:
        """The key of the forecaster's input that is fed s_H^adv (see the class doc)."""
        reads = [unravel_key(key) for key in self.forecaster.in_keys]
        candidates = [self._keys.history_adv, self._keys.history]
        if self.adversary is not None and not self.precomputed:
            candidates.insert(0, self.adversary.out_keys[0])
        for key in candidates:
            if unravel_key(key) in reads:
                return unravel_key(key)
        if len(reads) == 1:
            return reads[0]
        raise InvalidInputError(
            f"GameCost cannot tell which of the forecaster's in_keys {list(self.forecaster.in_keys)} is its history: "
            f"none is {[unravel_key(c) for c in candidates]}; rename with GameCost.set_keys(history=...)")

    def _set_in_keys(self) -> None:
        k = self._keys
        fed = self.forecaster_history_key()
        ins = [k.history, k.future, k.x0]
        if self.precomputed:
            ins.append(k.history_adv)
        elif self.adversary is not None:
            ins.extend(self.adversary.in_keys)
        ins.extend(key for key in self.forecaster.in_keys if unravel_key(key) != fed)
        unique: list[NestedKey] = []
        for key in ins:
            if unravel_key(key) not in [unravel_key(u) for u in unique]:
                unique.append(key)
        self.in_keys = unique
        self.out_keys = [k.history_adv, k.forecast, k.forecast_plan_cost, k.true_plan_cost, k.regret,
                         k.forecast_penalty, k.perturbation_penalty, k.total, k.loss]

    # -- the cost ---------------------------------------------------------------------
    def terms(self, tensordict: TensorDictBase, history_adv: Tensor, cost_true: Tensor | None = None
              ) -> dict[str, Tensor]:
        """The per-sample terms ``[N]`` of 𝒥 (and the forecast) at a given ``history_adv [N, H, p]``.

        Keys of the result are the field names of :class:`_AcceptedKeys` (``"total"``,
        ``"regret"``, ...). ``cost_true`` is J^C(u) if already known.
        """
        k = self._keys
        history, future, x0 = (read_input(tensordict, key, self) for key in (k.history, k.future, k.x0))
        if history_adv.shape != history.shape:
            raise ShapeError(f"the perturbed history must have the history's shape {list(history.shape)}, "
                             f"got {list(history_adv.shape)}")
        fed = self.forecaster_history_key()
        if fed != unravel_key(k.history_adv) and k.history_adv in tensordict.keys(include_nested=True):
            tensordict = tensordict.exclude(k.history_adv)  # what the forecaster is fed is s_H^adv already
        forecast = self.forecaster(_with(tensordict, fed, history_adv)).get(self.forecaster.out_keys[0])
        if forecast.shape != future.shape:
            raise ShapeError(
                f"the forecaster must return the future's shape {list(future.shape)} [N, F, q], "
                f"got {list(forecast.shape)}"
            )
        _, u_hat = self.controller.solve(x0, forecast)
        cost_hat = control_cost(self.controller, u_hat, x0, future)
        if cost_true is None:
            cost_true = tensordict.get(k.true_plan_cost, None)
        if cost_true is None:
            with torch.no_grad():  # the truth's plan depends on neither player
                _, u_true = self.controller.solve(x0, future)
                cost_true = control_cost(self.controller, u_true, x0, future)
        regret = cost_hat - cost_true
        forecast_pen = self.lambda_f * _weighted_sq_norm(future - forecast, self.future_scale)
        perturb_pen = -self.lambda_a * _weighted_sq_norm(history - history_adv, self.history_scale)
        return {"history_adv": history_adv, "forecast": forecast, "forecast_plan_cost": cost_hat,
                "true_plan_cost": cost_true, "regret": regret, "forecast_penalty": forecast_pen,
                "perturbation_penalty": perturb_pen, "total": regret + forecast_pen + perturb_pen}

    def with_adversary(self, adversary: TensorDictModuleBase | str | None) -> "GameCost":
        """A GameCost with the same forecaster, controller, λ's, scales, keys and
        :attr:`stack_restarts`, and another adversary (``None``, a module, or ``"precomputed"``)."""
        other = GameCost(self.forecaster, adversary, self.controller, self.lambda_f, self.lambda_a,
                         history_scale=self.history_scale, future_scale=self.future_scale)
        other.set_keys(**dataclasses.asdict(self._keys))
        other.stack_restarts = self.stack_restarts
        return other

    def adv_rows(self, tensordict: TensorDictBase) -> Tensor | None:
        """The input's ``adv_mask [N]`` (bool), or None where it has none (every row attacked)."""
        n = read_input(tensordict, self._keys.history, self).shape[0]
        mask = tensordict.get(self._keys.adv_mask, None)
        if mask is None:
            return None
        if mask.dtype != torch.bool or tuple(mask.shape) != (n,):
            raise ShapeError(f"{self._keys.adv_mask!r} must be a bool tensor [N] = [{n}], got {mask.dtype} "
                             f"{list(mask.shape)}")
        return mask

    def perturbed_history(self, tensordict: TensorDictBase, cost_true: Tensor | None = None) -> Tensor:
        """s_H^adv ``[N, H, p]`` as the adversary makes it (see the class doc; detached for a
        per-sample adversary)."""
        k = self._keys
        history = read_input(tensordict, k.history, self)
        rows = self.adv_rows(tensordict)
        if self.adversary is None:
            return history
        if self.precomputed:
            adv = tensordict.get(k.history_adv, None)
            if adv is None:
                raise KeyError(f"GameCost(adversary={self.PRECOMPUTED!r}) reads the perturbed history from "
                               f"{k.history_adv!r}, which the input lacks; set it, or pass adversary=None for "
                               f"the clean cost")
        elif self.per_sample:
            return self._best_response(tensordict, history, rows, cost_true)
        else:
            adv = self.adversary(tensordict.clone(recurse=False)).get(self.adversary.out_keys[0])
        if adv.shape != history.shape:
            raise ShapeError(f"the adversary must return the history's shape {list(history.shape)}, "
                             f"got {list(adv.shape)}")
        return adv if rows is None else torch.where(rows.reshape(-1, 1, 1), adv, history)

    def _best_response(self, tensordict: TensorDictBase, history: Tensor, rows: Tensor | None,
                       cost_true: Tensor | None) -> Tensor:
        if cost_true is None:
            cost_true = tensordict.get(self._keys.true_plan_cost, None)
        idx = None if rows is None or bool(rows.all()) else rows.nonzero().flatten()
        if idx is not None and idx.numel() == 0:
            return history
        sub = tensordict if idx is None else tensordict[idx]
        sub_true = cost_true if cost_true is None or idx is None else cost_true[idx]

        n = sub.batch_size[0]
        copies = {1: (sub, sub_true)}

        def cost_fn(history_adv: Tensor) -> Tensor:  # also R stacked copies [R·N] of the batch
            reps = history_adv.shape[0] // n if n else 1
            if reps not in copies:
                copies[reps] = (torch.cat([sub] * reps, 0), None if sub_true is None else sub_true.repeat(reps))
            td, true = copies[reps]
            return self.terms(td, history_adv, true)["total"]

        if isinstance(self.adversary, PerSampleAdversary) and self.stack_restarts:
            best = self.adversary.maximize(cost_fn, sub, stacked=True).detach()
        else:  # another per-sample adversary: the protocol's plain form
            best = self.adversary.maximize(cost_fn, sub).detach()
        if best.shape != sub.get(self._keys.history).shape:
            raise ShapeError(f"{type(self.adversary).__name__}.maximize must return the history's shape "
                             f"{list(sub.get(self._keys.history).shape)}, got {list(best.shape)}")
        return best if idx is None else history.index_copy(0, idx, best.to(history))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self._keys
        cost_true = tensordict.get(k.true_plan_cost, None)
        if cost_true is None and self.per_sample:  # computed once, not once per ascent step
            with torch.no_grad():
                x0, future = read_input(tensordict, k.x0, self), read_input(tensordict, k.future, self)
                _, u_true = self.controller.solve(x0, future)
                cost_true = control_cost(self.controller, u_true, x0, future)
        terms = self.terms(tensordict, self.perturbed_history(tensordict, cost_true), cost_true)
        out = TensorDict(batch_size=[], device=tensordict.device)
        for name, value in terms.items():
            out.set(getattr(k, name), value)
        out.set(k.loss, terms["total"].mean())
        return out
