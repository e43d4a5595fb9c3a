"""The robust schemes (design §4, §6): the paper's game against a network adversary (``robust``),
and the forecaster against the per-sample inner maximisation (``robust_pgd``), also on Data
Added's fresh draws (``robust_pgd_added``). Each trains, checks its own final point for an
equilibrium (:meth:`~robustgame.schemes.base.SchemeBase.diagnose`) and says what a resumed run
may change; a subclass that only defines ``training_set`` trains the same way on other rows.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import torch

from robustgame import keys
from robustgame.errors import ConfigError
from robustgame.options import check_ranges
from robustgame.plain import json_safe
from robustgame.registry import register
from robustgame.schemes.base import SchemeBase
from robustgame.schemes.game_training import (
    UnboundedAdversaryWarning, record_game, selection_for, training_set_with_costs, warn_if_growing,
)
from robustgame.schemes.options import GameConfig, InnerMaxConfig, check_forecaster_steps, check_schedule_resume
from robustgame.schemes.rows import n_added, original_rows, run_added_rows, with_adv_mask
from robustgame.scoring import true_plan_costs
from robustgame.seeding import seed_for

if TYPE_CHECKING:
    from tensordict import TensorDict

    from robustgame.context import ExperimentView, RunView

__all__ = ["GameScheme", "AttackedCopies", "PaperGame", "InnerMax", "InnerMaxAdded"]

log = __import__("logging").getLogger("robustgame.runner")


class GameScheme(SchemeBase):
    """What the game schemes share: model selection on ``selection`` data, the training curve
    with the validation score, and a subsample of the training set for the equilibrium check."""

    reads_sections = ("selection",)

    def training_curve(self, logs: dict[str, Any]) -> dict[str, list[float]] | None:
        log_ = logs.get(self.phase_name) or {}
        if not log_.get("game_cost"):
            return None
        curve = {"game_cost": list(log_["game_cost"])}
        sel = logs.get(f"{self.phase_name}_selection")
        if sel and sel.get("history"):
            curve["validation_step"] = [float(s) for s, _ in sel["history"]]
            curve["validation"] = [float(v) for _, v in sel["history"]]
        return curve

    def _subsample(self, ctx: "RunView") -> tuple["TensorDict", int]:
        """A seeded subsample of the scheme's training set for its equilibrium check, with the
        truth's plan cost solved for its rows only (the whole set's would be thrown away)."""
        cfg = ctx.cfg
        td = self.training_set(ctx.exp)
        n = td.batch_size[0]
        k = n if cfg.equilibrium.n_samples is None else min(n, cfg.equilibrium.n_samples)
        g = torch.Generator().manual_seed(seed_for(cfg.seed, "equilibrium-rows"))
        sub = td[torch.randperm(n, generator=g)[:k].to(td.device)]
        sub.set(keys.COST_TRUE_PLAN, true_plan_costs(ctx.exp.controller, sub, cfg.evaluation.batch_size))
        return sub, k


class AttackedCopies(GameScheme):
    """A robust scheme whose training set is the original rows plus ``schemes.n_added`` copies of
    training rows (the same rows Random copies) that its adversary perturbs, flagged in ``adv_mask``."""

    def training_set(self, exp: "ExperimentView") -> "TensorDict":
        train = original_rows(exp)
        idx = run_added_rows(exp).to(train.device)
        return with_adv_mask(torch.cat([train, train[idx].clone()], dim=0), train.batch_size[0])


@register("scheme", "robust")
class PaperGame(AttackedCopies):
    """The paper's game: the configured solver plays the forecaster against the network adversary
    (the ``adversary`` section), ``game.iterations`` steps, with model selection on validation.
    It leaves its final adversary θa* under ``"adversary"`` (the ``adversarial`` condition's)."""

    label, color = "Robust", "tab:red"
    section = "game"
    options_class = GameConfig
    resumable = ("iterations", "tol", "min_iterations")

    def run(self, ctx: "RunView") -> None:
        exp, name = ctx.exp, self.phase_name
        bounded = exp.cfg.adversary.args.get("bound") is not None
        if not bounded:
            warnings.warn("the adversary has no bound (adversary.bound): its best response may be unbounded, and "
                          "then the game has no equilibrium (design §6); watch perturbation_penalty in the log",
                          UnboundedAdversaryWarning, stacklevel=2)
        from robustgame.schemes.trainers import GameTrainer

        f = exp.forecaster(ctx.models["pretrained"])
        adversary = exp.adversary()
        trainer = GameTrainer(exp.game_cost(f, adversary), exp.solver(f, adversary),
                              training_set_with_costs(exp, self), self.options, seed_for(exp.cfg.seed, f"{name}-batches"))
        trainer.selection = selection_for(exp, name, f, trainer.snapshot)
        ctx.run_steps(name, trainer)
        if not bounded:
            warn_if_growing(ctx, name, trainer.log.get("perturbation_penalty", []))
        trainer.finalize()
        ctx.models[self.name] = f.state_dict()
        ctx.leave(self.name, "adversary", adversary.state_dict())
        record_game(ctx, name, trainer)

    def diagnose(self, ctx: "RunView") -> dict[str, Any]:
        """:func:`robustgame.check_equilibrium` on the forecaster's and the final adversary's
        parameters, on a subsample of the game's training set (``equilibrium.n_samples``)."""
        from robustgame.solvers.equilibrium import check_equilibrium

        exp, cfg, logs = ctx.exp, ctx.cfg, ctx.logs
        extra = {"iterations": int(logs.get(f"{self.phase_name}_iterations", 0)),
                 "converged_at": logs.get(f"{self.phase_name}_converged_at")}
        f = exp.forecaster(ctx.models[self.name], eval_mode=True)
        adversary = exp.adversary(ctx.left(self.name, "adversary"), eval_mode=True)
        game_cost = exp.game_cost(f, adversary)
        sub, k = self._subsample(ctx)
        torch.manual_seed(seed_for(cfg.seed, "equilibrium"))
        try:
            rep = check_equilibrium(lambda: game_cost(sub).get(keys.LOSS_GAME), list(f.parameters()),
                                    list(adversary.parameters()), **cfg.equilibrium.options)
        except Exception as exc:  # a failed check must not lose a finished run's results
            log.exception("the equilibrium check failed")
            return {"error": f"{type(exc).__name__}: {exc}", "n_samples": k, **extra}
        d = json_safe(rep.to_dict() if hasattr(rep, "to_dict") else dict(rep))
        d.update({"n_samples": k, **extra})
        return d


@register("scheme", "robust_pgd")
class InnerMax(AttackedCopies):
    """The forecaster against the per-sample inner maximisation (the ``pgd`` section): Adam steps
    on 𝒥 at δ* found by projected ascent in the box ``adversary.bound``·σ_H (``pgd.bound`` where
    set), with model selection on validation."""

    label, color = "Robust (PGD)", "tab:purple"
    needs_bound = True
    section = "pgd"
    options_class = InnerMaxConfig
    resumable = ("iterations",)

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        pc = cfg.section(cls.section)
        check_ranges(cls.section, pc, positive=("iterations", "steps", "restarts"), non_negative=("lr",),
                     positive_or_none=("batch_size", "step_size"))
        check_forecaster_steps(cls.section, pc)
        bound = pc.bound
        values = [] if bound is None else bound if isinstance(bound, list) else [bound]
        if isinstance(bound, list) and not bound:
            raise ConfigError(f"{cls.section}.bound must be a number > 0 or one per attacked channel, got an empty list")
        if any(v <= 0 for v in values):
            raise ConfigError(f"{cls.section}.bound must be > 0 (the box |δ| ≤ bound·σ_H), got {bound!r}; null trains "
                              f"against the threat model's adversary.bound")

    def preflight(self, exp: "ExperimentView") -> None:
        if self.options.bound is not None:  # its own box, checked against the attacked channels
            exp.inner_max(steps=self.options.steps, restarts=1, norm="sign", step_size=self.options.step_size,
                          seed=0, bound=self.options.bound)

    def check_resume(self, old: Any, new: Any, current: dict[str, Any] | None) -> None:
        check_schedule_resume(self.section, self.phase_name, old, new, current)

    def run(self, ctx: "RunView") -> None:
        from robustgame.schemes.trainers import InnerMaxTrainer

        exp, pc, name = ctx.exp, self.options, self.phase_name
        f = exp.forecaster(ctx.models["pretrained"])
        pgd = exp.inner_max(steps=pc.steps, restarts=pc.restarts, norm="sign", step_size=pc.step_size,
                            seed=seed_for(exp.cfg.seed, f"{name}-inner"), bound=pc.bound)
        trainer = InnerMaxTrainer(exp.game_cost(f, pgd), training_set_with_costs(exp, self), pc,
                                  seed_for(exp.cfg.seed, f"{name}-batches"))
        # selection scores what the scheme keeps (with pgd.ema_decay, the moving average)
        trainer.selection = selection_for(exp, name, trainer.kept()["forecaster"], trainer.snapshot)
        ctx.run_steps(name, trainer)
        trainer.finalize()
        ctx.models[self.name] = f.state_dict()
        record_game(ctx, name, trainer)

    def diagnose(self, ctx: "RunView") -> dict[str, Any]:
        """The per-sample minimax check (:func:`robustgame.solvers.equilibrium.check_per_sample_minimax`):
        the max player is each sample's δ in its box (projected gradient, Hessian on the free
        coordinates; exact, since the max player's Hessian is block-diagonal), the min player the
        forecaster's parameters."""
        from robustgame.solvers.equilibrium import check_per_sample_minimax

        exp, cfg = ctx.exp, ctx.cfg
        f = exp.forecaster(ctx.models[self.name], eval_mode=True)
        # the best response must be found to stationarity for the second-order test to mean
        # anything: a much stronger attack than training's, in float64, in the box the scheme
        # trained in (pgd.bound, else the threat model's)
        pgd = exp.inner_max(steps=300, restarts=2, norm="sign", seed=seed_for(cfg.seed, "equilibrium-pgd"),
                            bound=self.options.bound)
        sub, k = self._subsample(ctx)
        torch.manual_seed(seed_for(cfg.seed, "equilibrium-pgd"))
        try:
            # the two restarts ascend as one stacked batch (a fifth less time than in turn). Either
            # way is deterministic; they differ by the controller's float64 batch dependence
            # (~1e-14), which 300 ascent steps amplify to ~0.5 % in grad_norm_min: the report's
            # first-order numbers are that sensitive to z*, which is worth knowing when reading them
            rep = check_per_sample_minimax(exp.game_cost(f, pgd), sub, dtype=torch.float64)
        except Exception as exc:
            log.exception("the per-sample equilibrium check failed")
            return {"error": f"{type(exc).__name__}: {exc}", "n_samples": k}
        d = json_safe(rep.to_dict() if hasattr(rep, "to_dict") else dict(rep))
        d.update({"n_samples": k, "iterations": int(ctx.logs.get(f"{self.phase_name}_iterations", 0))})
        return d


@register("scheme", "robust_pgd_added")
class InnerMaxAdded(InnerMax):
    """``robust_pgd`` with Data Added's fresh draws as the rows it attacks: robustness and more
    data together."""

    label, color = "Robust (PGD, added data)", "tab:pink"
    splits = ("extra",)

    def training_set(self, exp: "ExperimentView") -> "TensorDict":
        from robustgame.datasets.augment import data_added

        train = original_rows(exp)
        return with_adv_mask(data_added(train, exp.data.splits["extra"], n_added(exp)), train.batch_size[0])
