"""Per-sample costs of a trained forecaster on a test condition, and the attacks that make
the attacked conditions.

The per-sample quantity the runner reports is the overall cost 𝒥 of design §1 for one test
example, with the test condition's input:

    cost_i = [J^C(û_i; x0_i, s_F,i) − J^C(u_i; x0_i, s_F,i)] + λf ‖s_F,i − ŝ_F,i‖²

where ŝ_F,i is the forecast from the clean history (conditions ``original``, ``ood``,
``real`` and the extra test sets) or from a perturbed one: ``adversarial`` (the history that
the final adversary θa* of the ``robust`` game perturbed, the same for every scheme) and
``attack`` (a fresh per-sample attack on *this* scheme's frozen forecaster, design §6). The
−λa ‖s_H − s_H^adv‖² term is left out unless ``evaluation.include_perturbation_penalty`` is
set (or, for ``attack`` alone, ``attack.objective: penalised``, design §7.1) (see :class:`~robustgame.configuration.loader.EvaluationConfig`). The norms use the same scales as
the game (the training data's stds, by default).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from robustgame import keys
from robustgame.costs import GameCost, control_cost

__all__ = ["true_plan_costs", "prepare_condition", "per_sample_costs", "attack_histories", "candidate_values",
           "worst_case"]


def true_plan_costs(controller, td: TensorDictBase, batch_size: int = 4096) -> torch.Tensor:
    """J^C(u; x0, s_F) ``[N]`` of the plan made on the truth (it depends on neither player,
    so the game and the evaluation compute it once per data set)."""
    out = []
    for start in range(0, td.batch_size[0], batch_size):
        chunk = td[start:start + batch_size]
        x0, future = chunk.get(keys.X0), chunk.get(keys.FUTURE)
        _, u = controller.solve(x0, future)
        out.append(control_cost(controller, u, x0, future))
    return torch.cat(out)


@torch.no_grad()
def prepare_condition(td: TensorDict, controller, adversary=None, batch_size: int = 4096) -> TensorDict:
    """A copy of a test set with the truth's plan cost cached (kept if ``td`` has it already) and,
    for the Synthetic Adversarial condition, ``history_adv`` from the (fixed) final adversary."""
    out = td.clone()
    if out.get(keys.COST_TRUE_PLAN, None) is None:
        out.set(keys.COST_TRUE_PLAN, true_plan_costs(controller, out, batch_size))
    if adversary is not None:
        adversary.eval()
        parts = []
        for start in range(0, out.batch_size[0], batch_size):
            chunk = out[start:start + batch_size].clone(recurse=False)
            parts.append(adversary(chunk).get(adversary.out_keys[0]))
        out.set(keys.HISTORY_ADV, torch.cat(parts))
    return out


def _precomputed_game(forecaster, controller, lambda_f, lambda_a, history_scale, future_scale, adversarial: bool):
    """𝒥 that reads the condition's precomputed ``history_adv`` (or the clean history)."""
    return GameCost(forecaster, "precomputed" if adversarial else None, controller, lambda_f, lambda_a,
                    history_scale=history_scale, future_scale=future_scale)


@torch.no_grad()
def per_sample_costs(
    forecaster, controller, td: TensorDict, lambda_f: float, lambda_a: float, *,
    history_scale: torch.Tensor | None, future_scale: torch.Tensor | None,
    include_perturbation_penalty: bool = False, batch_size: int = 4096,
) -> dict[str, torch.Tensor]:
    """Per-sample terms ``[N]`` (float64, CPU) on a condition prepared by :func:`prepare_condition`
    (with ``history_adv`` set on attacked conditions).

    Returns ``{"cost": reported per-sample cost, "regret", "forecast_penalty",
    "perturbation_penalty", "control_forecast_plan"}``.
    """
    forecaster.eval()
    game = _precomputed_game(forecaster, controller, lambda_f, lambda_a, history_scale, future_scale,
                             keys.HISTORY_ADV in td.keys())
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


def attack_histories(game_costs: list[GameCost], td: TensorDict, batch_size: int = 4096) -> torch.Tensor:
    """The worst case per sample over an ensemble of per-sample attacks.

    Args:
        game_costs: one 𝒥 per attack, each with a per-sample maximiser as its adversary and
            the same frozen forecaster (e.g. sign and ℓ2 steps).
        td: the clean condition ``[N]``, prepared by :func:`prepare_condition`.

    Returns:
        ``history_adv [N, H, p]``: for each sample, the attack's history with the largest 𝒥 of
        its own game (the max player's payoff, penalty included; a game with λa = 0, as the
        ``attack`` condition's reported objective builds, compares the reported cost),
        detached. :func:`worst_case` judges given histories by another cost.
    """
    best_h, best_total = None, None
    for game in game_costs:
        game.forecaster.eval()
        hs, totals = [], []
        for start in range(0, td.batch_size[0], batch_size):
            out = game(td[start:start + batch_size])
            hs.append(out.get(keys.HISTORY_ADV).detach())
            totals.append(out.get(keys.GAME_COST).detach())
        h, total = torch.cat(hs), torch.cat(totals)
        if best_h is None:
            best_h, best_total = h, total
        else:
            better = total > best_total
            best_total = torch.where(better, total, best_total)
            best_h = torch.where(better.reshape(-1, *([1] * (h.ndim - 1))), h, best_h)
    return best_h


@torch.no_grad()
def candidate_values(game: GameCost, td: TensorDict, history_adv: torch.Tensor, batch_size: int = 4096
                     ) -> torch.Tensor:
    """``game``'s per-sample total ``[N]`` (detached) with the forecast made from ``history_adv``
    ``[N, H, p]`` (``game``'s forecaster, controller and λ's; its own adversary is not used)."""
    fixed = game.with_adversary(GameCost.PRECOMPUTED)
    fixed.forecaster.eval()
    out = []
    for start in range(0, td.batch_size[0], batch_size):
        chunk = td[start:start + batch_size].clone(recurse=False)
        chunk.set(keys.HISTORY_ADV, history_adv[start:start + batch_size])
        out.append(fixed(chunk).get(keys.GAME_COST).detach())
    return torch.cat(out)


def worst_case(game: GameCost, td: TensorDict, candidates: dict[str, torch.Tensor], batch_size: int = 4096
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    """Per sample, the candidate perturbed history with the largest value of ``game``'s total.

    Args:
        game: the cost the candidates are judged by (:func:`candidate_values`).
        td: the clean condition ``[N]``.
        candidates: name -> ``history_adv [N, H, p]`` (e.g. one per member of an attack
            ensemble), in order: a tie goes to the first.

    Returns:
        ``(history_adv [N, H, p], value [N], winner [N], values)``: the worst history, its
        value, the index into ``candidates`` of the candidate it came from, and each
        candidate's values ``[N]`` by name.
    """
    if not candidates:
        raise ValueError("worst_case needs at least one candidate")
    values = {name: candidate_values(game, td, h, batch_size) for name, h in candidates.items()}
    best_h, best_v, winner = None, None, None
    for i, (name, h) in enumerate(candidates.items()):
        v = values[name]
        if best_h is None:
            best_h, best_v, winner = h.detach(), v, torch.zeros_like(v, dtype=torch.long)
            continue
        better = v > best_v
        best_v = torch.where(better, v, best_v)
        best_h = torch.where(better.reshape(-1, *([1] * (h.ndim - 1))), h.detach(), best_h)
        winner = torch.where(better, torch.full_like(winner, i), winner)
    return best_h, best_v, winner, values
