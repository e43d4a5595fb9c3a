"""``trades``: a robust training scheme with its own objective, in the spirit of TRADES.

TRADES (Zhang et al., ICML 2019) trains on the clean loss plus β times a term that measures how
much an attack inside the threat model changes the model. Here the loss is robustgame's game
cost 𝒥 per example, and the term is the gap between its attacked and its clean value::

    L(θ) = mean_i [ 𝒥_i(θ; s_H,i) + β · (𝒥_i(θ; s_H,i + δ*_i) − 𝒥_i(θ; s_H,i)) ],
    δ*_i = argmax_{δ in the box} 𝒥_i(θ; s_H,i + δ)        (projected ascent, held fixed)

β = 0 is clean training on 𝒥, β = 1 is adversarial training on every row, and β between them
trades clean cost for robustness. Every training row (the original set and ``schemes.n_added``
copies, as the other schemes have) gets both terms.

What it shows of robustgame's extension points, all from this one file:

* its **options** are the ``trades`` section (:class:`TradesConfig`: β and the inner
  maximisation's settings), checked when the configuration is read;
* its **training** is its own objective in the inner-max trainer's loop, checkpointed and resumed bit for bit by the run
  (``ctx.run_steps``), with model selection on validation data when ``selection.data`` is set;
* its **resume**: ``trades.iterations`` may change while its phase is not done;
* its **diagnostics**: the final forecaster's clean and attacked cost and their gap on a
  subsample of its training rows, under an attack stronger than training's
  (``results.json``'s ``diagnostics.trades``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from robustgame import keys, register
from robustgame.errors import ConfigError
from robustgame.schemes.game_training import record_game, selection_for
from robustgame.schemes.games import InnerMax
from robustgame.schemes.options import InnerMaxConfig
from robustgame.schemes.rows import original_rows, run_added_rows
from robustgame.schemes.trainers import InnerMaxTrainer
from robustgame.scoring import true_plan_costs
from robustgame.seeding import seed_for

__all__ = ["Trades", "TradesConfig", "TradesTrainer"]


@dataclass
class TradesConfig(InnerMaxConfig):
    """The ``trades`` section: :class:`~robustgame.schemes.options.InnerMaxConfig`'s settings of
    the forecaster's steps and of the inner maximisation, and β.

    Attributes:
        beta: the weight β of the attacked-minus-clean gap (0: clean training, 1: adversarial
            training on every row).
        diagnostic_steps: ascent steps of the attack the diagnostics use (stronger than training's).
    """

    beta: float = 0.5
    diagnostic_steps: int = 50


class TradesTrainer(InnerMaxTrainer):
    """:class:`~robustgame.schemes.trainers.InnerMaxTrainer` with the TRADES-style objective (its
    one overridden method): each step descends the clean 𝒥 plus β times the gap to 𝒥 at δ*. Its
    loop, checkpoint, minibatches, learning-rate schedule and model selection are the inner-max
    trainer's."""

    def __init__(self, game_cost, clean_cost, data, cfg: TradesConfig, seed: int, selection=None) -> None:
        super().__init__(game_cost, data, cfg, seed, selection)
        self.clean_cost = clean_cost  # 𝒥 of the same forecaster on the clean histories

    objective_name = "the TRADES objective"

    def objective(self, batch):
        """clean 𝒥 + β (𝒥 at δ* − clean 𝒥), with both terms logged."""
        attacked = self.game_cost(batch).get(keys.LOSS_GAME)  # δ* found, then held fixed (Danskin)
        clean = self.clean_cost(batch).get(keys.LOSS_GAME)
        loss = clean + self.cfg.beta * (attacked - clean)
        return loss, {"clean_cost": float(clean.detach()), "attacked_cost": float(attacked.detach())}


@register("scheme", "trades")
class Trades(InnerMax):
    """The clean 𝒥 plus β times the attacked-minus-clean gap (module docstring), from the
    pre-trained forecaster, in the threat model's box."""

    label, color = "TRADES", "tab:cyan"
    section = "trades"
    options_class = TradesConfig
    resumable = ("iterations",)

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        super().check_config(cfg, name)
        opts = cfg.section(cls.section)
        if not 0.0 <= opts.beta:
            raise ConfigError(f"{cls.section}.beta must be ≥ 0 (0: clean training, 1: adversarial training), "
                              f"got {opts.beta}")
        if opts.diagnostic_steps <= 0:
            raise ConfigError(f"{cls.section}.diagnostic_steps must be positive, got {opts.diagnostic_steps}")

    def training_set(self, exp: Any):
        """The original rows and ``schemes.n_added`` copies of them (Random's rows), every row
        attacked: no ``adv_mask``."""
        train = original_rows(exp)
        idx = run_added_rows(exp).to(train.device)
        return torch.cat([train, train[idx].clone()], dim=0)

    def _costs(self, exp: Any, forecaster: torch.nn.Module, steps: int, label: str):
        opts = self.options
        pgd = exp.inner_max(steps=steps, restarts=opts.restarts, norm="sign", step_size=opts.step_size,
                            seed=seed_for(exp.cfg.seed, f"{self.phase_name}-{label}"), bound=opts.bound)
        return exp.game_cost(forecaster, pgd), exp.game_cost(forecaster, None)

    def run(self, ctx: Any) -> None:
        exp, name = ctx.exp, self.phase_name
        f = exp.forecaster(ctx.models["pretrained"])
        td = self.training_set(exp)
        td.set(keys.COST_TRUE_PLAN, true_plan_costs(exp.controller, td, exp.cfg.evaluation.batch_size))
        attacked, clean = self._costs(exp, f, self.options.steps, "inner")
        trainer = TradesTrainer(attacked, clean, td, self.options, seed_for(exp.cfg.seed, f"{name}-batches"))
        trainer.selection = selection_for(exp, name, f, trainer.snapshot)
        ctx.run_steps(name, trainer)
        trainer.finalize()
        ctx.models[self.name] = f.state_dict()
        record_game(ctx, name, trainer)

    def diagnose(self, ctx: Any) -> dict[str, Any]:
        """The kept forecaster's mean clean and attacked 𝒥 on ``equilibrium.n_samples`` of its
        training rows, the attack ``trades.diagnostic_steps`` steps long, and their gap."""
        exp = ctx.exp
        f = exp.forecaster(ctx.models[self.name], eval_mode=True)
        sub, k = self._subsample(ctx)
        attacked, clean = self._costs(exp, f, self.options.diagnostic_steps, "diagnostics")
        with torch.no_grad():
            c = float(clean(sub).get(keys.LOSS_GAME))
        a = float(attacked(sub).get(keys.LOSS_GAME).detach())
        return {"kind": "robustness gap", "clean_cost": c, "attacked_cost": a, "gap": a - c, "n_samples": k,
                "attack_steps": self.options.diagnostic_steps,
                "iterations": int(ctx.logs.get(f"{self.phase_name}_iterations", 0))}
