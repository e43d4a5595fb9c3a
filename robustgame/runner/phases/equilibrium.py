"""``equilibrium``: is the final point of each robust scheme a local equilibrium (SPEC §2)?

``robust``: :func:`robustgame.check_equilibrium` on the forecaster's and the network adversary's
parameters. ``robust_pgd``: the max player is the per-sample perturbation δ in its box, so the
check is per sample (projected gradient, Hessian on the free coordinates; exact, since the max
player's Hessian is block-diagonal) with the forecaster's parameters as the min player.
"""

from __future__ import annotations

from typing import Any

import torch

from robustgame import keys
from robustgame.seeding import seed_for
from robustgame.runner.context import RunContext, log
from robustgame.runner.schemes import scheme_training_set
from robustgame.schemes.trainers import true_plan_costs

__all__ = ["Equilibrium"]


def _plain(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (v.tolist() if isinstance(v, torch.Tensor) else v) for k, v in d.items()}


class Equilibrium:
    """Reports under ``state["equilibrium"]`` (``robust``) and ``state["equilibrium_pgd"]``."""

    name = "equilibrium"

    def _subsample(self, ctx: RunContext, scheme: str):
        """A seeded subsample of the scheme's training set, with the truth's plan cost solved for
        its rows only (the whole set's would be thrown away)."""
        td = scheme_training_set(scheme, ctx.exp)
        n = td.batch_size[0]
        k = n if ctx.cfg.equilibrium.n_samples is None else min(n, ctx.cfg.equilibrium.n_samples)
        g = torch.Generator().manual_seed(seed_for(ctx.cfg.seed, "equilibrium-rows"))
        sub = td[torch.randperm(n, generator=g)[:k].to(td.device)]
        sub.set(keys.COST_TRUE_PLAN, true_plan_costs(ctx.exp.controller, sub, ctx.cfg.evaluation.batch_size))
        return sub, k

    def _robust(self, ctx: RunContext) -> dict[str, Any]:
        exp, cfg = ctx.exp, ctx.cfg
        logs = ctx.state["logs"]
        extra = {"iterations": int(logs.get("robust_iterations", 0)), "converged_at": logs.get("robust_converged_at")}
        from robustgame.solvers.equilibrium import check_equilibrium

        f = exp.forecaster(ctx.state["models"]["robust"], eval_mode=True)
        adversary = exp.adversary(ctx.state["models"]["adversary"], eval_mode=True)
        game_cost = exp.game_cost(f, adversary)
        sub, k = self._subsample(ctx, "robust")
        torch.manual_seed(seed_for(cfg.seed, "equilibrium"))

        def closure() -> torch.Tensor:
            return game_cost(sub).get(keys.LOSS_GAME)

        try:
            rep = check_equilibrium(closure, list(f.parameters()), list(adversary.parameters()),
                                    **cfg.equilibrium.options)
        except Exception as exc:  # a failed check must not lose a finished run's results
            log.exception("the equilibrium check failed")
            return {"error": f"{type(exc).__name__}: {exc}", "n_samples": k, **extra}
        d = _plain(rep.to_dict() if hasattr(rep, "to_dict") else dict(rep))
        d.update({"n_samples": k, **extra})
        return d

    def _robust_pgd(self, ctx: RunContext) -> dict[str, Any]:
        exp, cfg = ctx.exp, ctx.cfg
        from robustgame.solvers.equilibrium import check_per_sample_minimax

        f = exp.forecaster(ctx.state["models"]["robust_pgd"], eval_mode=True)
        # the best response must be found to stationarity for the second-order test to mean
        # anything: a much stronger attack than training's, in float64
        # of the game the scheme played: in the box it trained in (pgd.bound, else the threat model's)
        pgd = exp.inner_max(steps=300, restarts=2, norm="sign", seed=seed_for(cfg.seed, "equilibrium-pgd"),
                            bound=cfg.pgd.bound)
        sub, k = self._subsample(ctx, "robust_pgd")
        torch.manual_seed(seed_for(cfg.seed, "equilibrium-pgd"))
        try:
            # the two restarts ascend as one stacked batch (a fifth less time than in turn). Either
            # way is deterministic; they differ by the controller's float64 batch dependence
            # (~1e-14), which 300 ascent steps amplify to ~0.5 % in grad_norm_min: the report's
            # first-order numbers are that sensitive to z*, which is worth knowing when reading them
            game_cost = exp.game_cost(f, pgd)
            rep = check_per_sample_minimax(game_cost, sub, dtype=torch.float64)
        except Exception as exc:
            log.exception("the per-sample equilibrium check failed")
            return {"error": f"{type(exc).__name__}: {exc}", "n_samples": k}
        d = _plain(rep.to_dict() if hasattr(rep, "to_dict") else dict(rep))
        d.update({"n_samples": k, "iterations": int(ctx.state["logs"].get("robust_pgd_iterations", 0))})
        return d

    def run(self, ctx: RunContext) -> None:
        schemes = ctx.cfg.schemes.run
        with ctx.timed(self.name):
            if not ctx.cfg.equilibrium.enabled:
                ctx.state["equilibrium"] = {"skipped": True}
                return
            if "robust" in schemes:
                ctx.state["equilibrium"] = self._robust(ctx)
            if "robust_pgd" in schemes:
                ctx.state["equilibrium_pgd"] = self._robust_pgd(ctx)
