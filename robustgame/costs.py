"""The control cost J^C and the game cost 𝒥 (SPEC §1, paper eq. (2)).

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
from tensordict.utils import NestedKey
from torch import Tensor

from robustgame import keys
from robustgame.controllers.base import ControllerBase
from robustgame.controllers.problem import MPCProblem
from robustgame.errors import ShapeError

__all__ = ["control_cost", "GameCost"]


def control_cost(problem: MPCProblem | ControllerBase, u: Tensor, x0: Tensor, future: Tensor) -> Tensor:
    """J^C(u; x0, s_F) ``[N]``: roll the plan u ``[N, F, m]`` out from x0 ``[N, n]`` through the
    problem's linear dynamics (the true future ``[N, F, q]`` as exogenous input) and score
    stage + terminal tracking of the true future plus control effort.
    """
    if isinstance(problem, ControllerBase):
        problem = problem.problem
    return problem.control_cost(u, x0, future)


def _weighted_sq_norm(diff: Tensor, scale: Tensor | None) -> Tensor:
    """Per-sample Σ_{t,c} (diff / scale_c)² for diff ``[N, T, c]``."""
    if scale is not None:
        diff = diff / scale.to(diff)
    return diff.pow(2).flatten(1).sum(dim=1)


class GameCost(TensorDictModuleBase):
    """The game cost 𝒥 as a TensorDict loss module; each term is written under its own key.

    Args:
        forecaster: a TensorDict module that reads the history key and writes the forecast
            key. In the game it is run on a shallow copy of the input whose history entry holds
            the *perturbed* history, so one forecaster serves clean and attacked inputs.
        adversary: a TensorDict module that reads the history and writes the perturbed history,
            or ``None`` (no attack: s_H^adv = s_H, as in evaluation on clean data).
        controller: a :class:`~robustgame.controllers.base.ControllerBase`.
        lambda_f, lambda_a: the weights λf and λa.
        history_scale, future_scale: optional per-channel scales ``[p]`` and ``[q]``: the two
            norms are taken of ``diff / scale`` (use the data's standard deviations so that
            channels in different units weigh alike). Default: no scaling.

    Returns a new TensorDict with ``batch_size=[]`` (as torchrl's losses do, since 𝒥 is a
    scalar) holding ``history_adv`` and ``forecast`` and (``[N]`` unless noted): ``("game", "control_forecast_plan")`` J^C(û),
    ``("game", "control_true_plan")`` J^C(u), ``("game", "regret")`` their difference,
    ``("game", "forecast_penalty")`` λf‖s_F − ŝ_F‖², ``("game", "perturbation_penalty")``
    −λa‖s_H − s_H^adv‖² (signed as in 𝒥), ``("game", "total")``, and ``("loss", "game")`` [] the
    batch mean. If the input already holds ``("game", "control_true_plan")`` it is reused: the
    truth's plan does not depend on either player, so a training loop may compute it once.

    Example::

        >>> loss = GameCost(forecaster, adversary, controller, lambda_f=2.0, lambda_a=2.0)
        >>> out = loss(batch)
        >>> out["loss", "game"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Keys the loss reads and writes; rename with :meth:`set_keys`.

        Attributes:
            history, future, x0: dataset entries.
            history_adv: the adversary's output.
            forecast: the forecaster's output.
            forecast_plan_cost, true_plan_cost, regret, forecast_penalty,
            perturbation_penalty, total: per-sample terms.
            loss: the scalar 𝒥.
        """

        history: NestedKey = keys.HISTORY
        future: NestedKey = keys.FUTURE
        x0: NestedKey = keys.X0
        history_adv: NestedKey = keys.HISTORY_ADV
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
        adversary: TensorDictModuleBase | None,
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
        self.forecaster = forecaster
        self.adversary = adversary
        self.controller = controller
        self.lambda_f = float(lambda_f)
        self.lambda_a = float(lambda_a)
        self.history_scale = None if history_scale is None else torch.as_tensor(history_scale, dtype=torch.float64)
        self.future_scale = None if future_scale is None else torch.as_tensor(future_scale, dtype=torch.float64)
        self._keys = self._AcceptedKeys()
        self._refresh_keys()

    # -- keys -------------------------------------------------------------------------
    @property
    def tensor_keys(self) -> "_AcceptedKeys":
        return self._keys

    def set_keys(self, **renames: NestedKey | None) -> None:
        """Rename keys (``None`` restores a default); unknown names raise with the valid ones."""
        fields = [f.name for f in dataclasses.fields(self._AcceptedKeys)]
        from robustgame.registry import check_config_keys

        check_config_keys(renames, fields, "GameCost.set_keys")
        defaults = self._AcceptedKeys()
        for name, value in renames.items():
            setattr(self._keys, name, getattr(defaults, name) if value is None else value)
        self._refresh_keys()

    def _refresh_keys(self) -> None:
        k = self._keys
        self.in_keys = [k.history, k.future, k.x0]
        self.out_keys = [k.history_adv, k.forecast, k.forecast_plan_cost, k.true_plan_cost, k.regret,
                         k.forecast_penalty, k.perturbation_penalty, k.total, k.loss]

    # -- the cost ---------------------------------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self._keys
        history = tensordict.get(k.history)
        future = tensordict.get(k.future)
        x0 = tensordict.get(k.x0)

        if self.adversary is None:
            history_adv = history
        else:
            history_adv = self.adversary(tensordict.clone(recurse=False)).get(self.adversary.out_keys[0])
            if history_adv.shape != history.shape:
                raise ShapeError(
                    f"the adversary must return the history's shape {list(history.shape)}, "
                    f"got {list(history_adv.shape)}"
                )
        attacked = tensordict.clone(recurse=False).set(k.history, history_adv)
        forecast = self.forecaster(attacked).get(self.forecaster.out_keys[0])
        if forecast.shape != future.shape:
            raise ShapeError(
                f"the forecaster must return the future's shape {list(future.shape)} [N, F, q], "
                f"got {list(forecast.shape)}"
            )

        _, u_hat = self.controller.solve(x0, forecast)
        cost_hat = self.controller.control_cost(u_hat, x0, future)
        cost_true = tensordict.get(k.true_plan_cost, None)
        if cost_true is None:
            with torch.no_grad():  # the truth's plan depends on neither player
                _, u_true = self.controller.solve(x0, future)
                cost_true = self.controller.control_cost(u_true, x0, future)

        regret = cost_hat - cost_true
        forecast_pen = self.lambda_f * _weighted_sq_norm(future - forecast, self.future_scale)
        perturb_pen = -self.lambda_a * _weighted_sq_norm(history - history_adv, self.history_scale)
        total = regret + forecast_pen + perturb_pen

        out = TensorDict(batch_size=[], device=tensordict.device)
        out.set(k.history_adv, history_adv)
        out.set(k.forecast, forecast)
        out.set(k.forecast_plan_cost, cost_hat)
        out.set(k.true_plan_cost, cost_true)
        out.set(k.regret, regret)
        out.set(k.forecast_penalty, forecast_pen)
        out.set(k.perturbation_penalty, perturb_pen)
        out.set(k.total, total)
        out.set(k.loss, total.mean())
        return out
