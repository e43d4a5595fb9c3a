"""Per-sample costs of a trained forecaster on a test condition.

The per-sample quantity the runner reports is the overall cost 𝒥 of SPEC §1 for one test
example, with the test condition's input:

    cost_i = [J^C(û_i; x0_i, s_F,i) − J^C(u_i; x0_i, s_F,i)] + λf ‖s_F,i − ŝ_F,i‖²

where ŝ_F,i is the forecast from the clean history (conditions ``original``, ``ood``,
``real``) or from the history the final adversary θa* perturbed (``adversarial``). On the
clean conditions s_H^adv = s_H, so this *is* 𝒥; on ``adversarial`` the −λa ‖s_H − s_H^adv‖²
term is left out unless ``evaluation.include_perturbation_penalty`` is set, because it is the
same for every scheme and would only shift every mean (see
:class:`~robustgame.runner.config.EvaluationConfig`). The norms use the same scales as the
game (the training data's stds, by default).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.costs import GameCost
from robustgame.runner.train import true_plan_costs

__all__ = ["prepare_condition", "per_sample_costs", "forecasts"]


@torch.no_grad()
def prepare_condition(td: TensorDict, controller, adversary=None, batch_size: int = 4096) -> TensorDict:
    """A copy of a test set with the truth's plan cost cached and, for the Synthetic
    Adversarial condition, ``history_adv`` from the (fixed) final adversary."""
    out = td.clone()
    out.set(keys.COST_TRUE_PLAN, true_plan_costs(controller, out, batch_size))
    if adversary is not None:
        adversary.eval()
        parts = []
        for start in range(0, out.batch_size[0], batch_size):
            chunk = out[start:start + batch_size].clone(recurse=False)
            parts.append(adversary(chunk).get(adversary.out_keys[0]))
        out.set(keys.HISTORY_ADV, torch.cat(parts))
    return out


class _Fixed(torch.nn.Module):
    """A stand-in adversary returning a precomputed ``history_adv`` (the same perturbed
    histories for every scheme)."""

    in_keys = [keys.HISTORY]
    out_keys = [keys.HISTORY_ADV]

    def forward(self, td):
        return td


@torch.no_grad()
def per_sample_costs(
    forecaster, controller, td: TensorDict, lambda_f: float, lambda_a: float, *,
    history_scale: torch.Tensor | None, future_scale: torch.Tensor | None,
    include_perturbation_penalty: bool = False, batch_size: int = 4096,
) -> dict[str, torch.Tensor]:
    """Per-sample terms ``[N]`` (float64, CPU) on a condition prepared by :func:`prepare_condition`.

    Returns ``{"cost": reported per-sample cost, "regret", "forecast_penalty",
    "perturbation_penalty", "control_forecast_plan"}``.
    """
    forecaster.eval()
    adversarial = keys.HISTORY_ADV in td.keys()
    game = GameCost(forecaster, _Fixed() if adversarial else None, controller, lambda_f, lambda_a,
                    history_scale=history_scale, future_scale=future_scale)
    parts: dict[str, list[torch.Tensor]] = {k: [] for k in
                                             ("regret", "forecast_penalty", "perturbation_penalty", "control_forecast_plan")}
    for start in range(0, td.batch_size[0], batch_size):
        out = game(td[start:start + batch_size])
        parts["regret"].append(out.get(keys.REGRET))
        parts["forecast_penalty"].append(out.get(keys.FORECAST_PENALTY))
        parts["perturbation_penalty"].append(out.get(keys.PERTURBATION_PENALTY))
        parts["control_forecast_plan"].append(out.get(keys.COST_FORECAST_PLAN))
    res = {k: torch.cat(v).detach().to("cpu", torch.float64) for k, v in parts.items()}
    cost = res["regret"] + res["forecast_penalty"]
    if include_perturbation_penalty:
        cost = cost + res["perturbation_penalty"]
    res["cost"] = cost
    return res


@torch.no_grad()
def forecasts(forecaster, td: TensorDict) -> torch.Tensor:
    """Clean forecasts ``[N, F, q]`` of a (small) test set, for plots."""
    forecaster.eval()
    return forecaster(td.select(*forecaster.in_keys).clone(recurse=False)).get(forecaster.out_keys[0])


def as_list(t: torch.Tensor) -> list[Any]:
    return [float(v) for v in t.reshape(-1).tolist()]
