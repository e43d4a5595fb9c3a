"""How the robust schemes train (:mod:`robustgame.schemes.games` says on what): the paper's game
(``robust``) and the forecaster against the per-sample inner maximisation (``robust_pgd``), both
with optional model selection on validation data."""

from __future__ import annotations

import warnings
from typing import Callable

import torch

from robustgame import keys
from robustgame.runner.build import Experiment, build_solver
from robustgame.seeding import seed_for
from robustgame.scoring import attack_histories, per_sample_costs, prepare_condition
from robustgame.runner.context import RunContext
from robustgame.schemes.selection import Selection
from robustgame.schemes.trainers import GameTrainer, InnerMaxTrainer, true_plan_costs

__all__ = ["RobustGame", "RobustPGD", "validation_score", "UnboundedAdversaryWarning"]


class UnboundedAdversaryWarning(UserWarning):
    """The adversary has no box: its best response may be unbounded (SPEC §6)."""


def cost_kwargs(exp: Experiment) -> dict:
    """The reported per-sample cost's settings (λ's, scales), the same for every condition."""
    cfg = exp.cfg
    scale = cfg.game.scale_by_std
    return dict(lambda_f=cfg.game.lambda_f, lambda_a=cfg.game.lambda_a,
                history_scale=exp.stat("history_std") if scale else None,
                future_scale=exp.stat("future_std") if scale else None,
                include_perturbation_penalty=cfg.evaluation.include_perturbation_penalty,
                batch_size=cfg.evaluation.batch_size)


def validation_score(exp: Experiment, label: str) -> Callable[[torch.nn.Module], float] | None:
    """``forecaster -> score`` on ``selection.data`` (lower is better): the mean clean cost plus,
    with ``selection.attack_steps > 0``, the mean cost under a short per-sample attack; ``None``
    without selection data."""
    sel = exp.cfg.selection
    if sel.data is None:
        return None
    td = prepare_condition(exp.data_ref(sel.data, "selection.data"), exp.controller, None,
                           exp.cfg.evaluation.batch_size)
    kw = cost_kwargs(exp)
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


def _selection(exp: Experiment, label: str, forecaster, snapshot) -> Selection | None:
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


def _warn_if_growing(ctx: RunContext, penalty: list[float]) -> None:
    if perturbation_keeps_growing(penalty):
        msg = ("the unbounded adversary's perturbations were still growing when the game ended (its penalty "
               f"more than doubled over the last tenth of the steps, to {-penalty[-1]:.4g}): its best response may "
               "not exist; bound it (adversary.bound)")
        ctx.note(f"[robust] warning: {msg}")
        ctx.state["logs"]["robust_perturbation_warning"] = msg
        warnings.warn(msg, UnboundedAdversaryWarning, stacklevel=2)


def _training_set(exp: Experiment, scheme):
    """The scheme's training set with the true plan's control cost of every row (𝒥's baseline)."""
    td = scheme.training_set(exp)
    td.set(keys.COST_TRUE_PLAN, true_plan_costs(exp.controller, td, exp.cfg.evaluation.batch_size))
    return td


def _record(ctx: RunContext, name: str, trainer) -> None:
    logs = ctx.state["logs"]
    logs[name] = trainer.log
    logs[f"{name}_converged_at"] = trainer.converged_at
    logs[f"{name}_iterations"] = trainer.iteration
    sel = trainer.selection
    logs[f"{name}_selection"] = None if sel is None else {
        "best_step": sel.best_step, "best_score": sel.best_score, "stopped_at": trainer.stopped_at,
        "history": [list(h) for h in sel.history]}


class RobustGame:
    """``robust``: from the pre-trained forecaster, the paper's game on the scheme's training set
    (the original set plus ``n_added`` copies of training histories that the network adversary
    perturbs), with the configured solver."""

    def __init__(self, scheme) -> None:
        self.scheme = scheme
        self.name = scheme.phase_name

    def run(self, ctx: RunContext) -> None:
        exp = ctx.exp
        if exp.cfg.adversary.args.get("bound") is None:
            warnings.warn("the adversary has no bound (adversary.bound): its best response may be unbounded, and "
                          "then the game has no equilibrium (SPEC §6); watch perturbation_penalty in the log",
                          UnboundedAdversaryWarning, stacklevel=2)
        f = exp.forecaster(ctx.state["models"]["pretrained"])
        adversary = exp.adversary()
        game_cost = exp.game_cost(f, adversary)
        solver = build_solver(exp.cfg, f, adversary)
        trainer = GameTrainer(game_cost, solver, _training_set(exp, self.scheme), exp.cfg.game,
                              seed_for(exp.cfg.seed, f"{self.name}-batches"))
        trainer.selection = _selection(exp, self.name, f, trainer.snapshot)
        ctx.run_steps(self.name, trainer)
        if exp.cfg.adversary.args.get("bound") is None:
            _warn_if_growing(ctx, trainer.log.get("perturbation_penalty", []))
        trainer.finalize()
        ctx.state["models"][self.scheme.name] = f.state_dict()
        if self.scheme.name == "robust":
            # the paper's θa*: what the `adversarial` condition and the equilibrium check read; a
            # plugin's game (a subclass, run after `robust`) must not replace it
            ctx.state["models"]["adversary"] = adversary.state_dict()
        _record(ctx, self.name, trainer)


class RobustPGD:
    """``robust_pgd``: from the pre-trained forecaster, Adam steps on 𝒥 at the per-sample
    inner maximiser δ* of the added rows (SPEC §6), with the same λ's, box and added rows
    (the box ``pgd.bound`` instead, where it is set).

    The scheme says what it trains on: ``robust_pgd_added`` is the same training on Data Added's
    rows, the fresh draws being the rows the inner maximisation attacks.
    """

    def __init__(self, scheme) -> None:
        self.scheme = scheme
        self.name = scheme.phase_name

    def run(self, ctx: RunContext) -> None:
        exp = ctx.exp
        pc = exp.cfg.pgd
        f = exp.forecaster(ctx.state["models"]["pretrained"])
        pgd = exp.inner_max(steps=pc.steps, restarts=pc.restarts, norm="sign", step_size=pc.step_size,
                            seed=seed_for(exp.cfg.seed, f"{self.name}-inner"), bound=pc.bound)
        game_cost = exp.game_cost(f, pgd)
        trainer = InnerMaxTrainer(game_cost, _training_set(exp, self.scheme), pc,
                                  seed_for(exp.cfg.seed, f"{self.name}-batches"))
        # selection scores what the scheme keeps (with pgd.ema_decay, the moving average)
        trainer.selection = _selection(exp, self.name, trainer.kept()["forecaster"], trainer.snapshot)
        ctx.run_steps(self.name, trainer)
        trainer.finalize()
        ctx.state["models"][self.scheme.name] = f.state_dict()
        _record(ctx, self.name, trainer)
