"""What the game schemes (:mod:`robustgame.schemes.games`) share: model selection on
validation data, their training set with the truth's plan costs, the record of a finished game
in the run's logs, and the warning for an adversary whose best response does not exist."""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Callable

import torch

from robustgame import keys
from robustgame.schemes.selection import Selection
from robustgame.scoring import attack_histories, per_sample_costs, prepare_condition, true_plan_costs
from robustgame.seeding import seed_for

if TYPE_CHECKING:
    from tensordict import TensorDict

    from robustgame.context import ExperimentView, RunView

__all__ = ["validation_score", "selection_for", "training_set_with_costs", "record_game", "warn_if_growing",
           "perturbation_keeps_growing", "UnboundedAdversaryWarning"]


class UnboundedAdversaryWarning(UserWarning):
    """The adversary has no box: its best response may be unbounded (design §6)."""


def validation_score(exp: "ExperimentView", label: str, td: TensorDict | None = None
                     ) -> Callable[[torch.nn.Module], float] | None:
    """``forecaster -> score`` on ``selection.data`` (lower is better): the mean clean cost plus,
    with ``selection.attack_steps > 0``, the mean cost under a short per-sample attack; ``None``
    without selection data. ``td``: that data already prepared (the truth's plan costs solved),
    where the caller has it."""
    sel = exp.cfg.selection
    if sel.data is None:
        return None
    if td is None:
        td = prepare_condition(exp.data_ref(sel.data, "selection.data"), exp.controller, None,
                               exp.cfg.evaluation.batch_size)
    kw = exp.cost_kwargs()
    attacked = sel.attack_steps > 0 and exp.cfg.adversary.args.get("bound") is not None

    def score(forecaster: torch.nn.Module) -> float:
        forecaster.eval()
        value = float(per_sample_costs(forecaster, exp.controller, td, **kw)["cost"].mean())
        if attacked:
            # a fixed seed per check, so every iterate is scored against the same random starts
            pgd = exp.inner_max(steps=sel.attack_steps, restarts=1, norm="sign",
                                seed=seed_for(exp.cfg.seed, f"{label}-validation"))
            adv = td.clone(recurse=False)
            adv.set(keys.HISTORY_ADV, attack_histories([exp.game_cost(forecaster, pgd)], td,
                                                       exp.cfg.evaluation.batch_size))
            value += float(per_sample_costs(forecaster, exp.controller, adv, **kw)["cost"].mean())
        return value

    return score


def selection_for(exp: "ExperimentView", label: str, forecaster, snapshot) -> Selection | None:
    score = validation_score(exp, label)
    if score is None:
        return None
    sel = exp.cfg.selection
    return Selection(lambda: score(forecaster), snapshot, sel.every, sel.patience)


def perturbation_keeps_growing(penalty: list[float]) -> bool:
    """Whether the adversary's penalty λa‖δ/σ_H‖² (logged as its negative) is still growing at the
    end of the game: its mean over the last tenth of the steps more than twice that of the tenth
    before (a sign that the unbounded best response does not exist)."""
    n = len(penalty) // 10
    if n < 1:
        return False
    late = -sum(penalty[-n:]) / n
    before = -sum(penalty[-2 * n:-n]) / n
    return late > 2.0 * max(before, 1e-12)


def warn_if_growing(ctx: "RunView", name: str, penalty: list[float]) -> None:
    """Warn (and log under ``<name>_perturbation_warning``) if phase ``name``'s unbounded
    adversary was still growing at the end (:func:`perturbation_keeps_growing`)."""
    if perturbation_keeps_growing(penalty):
        msg = ("the unbounded adversary's perturbations were still growing when the game ended (its penalty "
               f"more than doubled over the last tenth of the steps, to {-penalty[-1]:.4g}): its best response may "
               "not exist; bound it (adversary.bound)")
        ctx.note(f"[{name}] warning: {msg}")
        ctx.logs[f"{name}_perturbation_warning"] = msg
        warnings.warn(msg, UnboundedAdversaryWarning, stacklevel=2)


def training_set_with_costs(exp: "ExperimentView", scheme):
    """The scheme's training set with the true plan's control cost of every row (𝒥's baseline)."""
    td = scheme.training_set(exp)
    td.set(keys.COST_TRUE_PLAN, true_plan_costs(exp.controller, td, exp.cfg.evaluation.batch_size))
    return td


def record_game(ctx: "RunView", name: str, trainer) -> None:
    logs = ctx.logs
    logs[name] = trainer.log
    logs[f"{name}_converged_at"] = trainer.converged_at
    logs[f"{name}_iterations"] = trainer.iteration
    sel = trainer.selection
    logs[f"{name}_selection"] = None if sel is None else {
        "best_step": sel.best_step, "best_score": sel.best_score, "stopped_at": trainer.stopped_at,
        "history": [list(h) for h in sel.history]}
