"""The pre-training phase: every scheme starts from its forecaster (the MSE fine-tuning of the
baselines and the oracle is :class:`robustgame.schemes.finetuned.FinetunedScheme`)."""

from __future__ import annotations

from robustgame.seeding import seed_for
from robustgame.runner.context import RunContext
from robustgame.schemes.trainers import MSETrainer

__all__ = ["Pretrain"]


class Pretrain:
    """``pretrain``: the forecaster, with MSE on the original training set (every scheme starts here)."""

    name = "pretrain"

    def run(self, ctx: RunContext) -> None:
        exp = ctx.exp
        f = exp.forecaster()
        trainer = MSETrainer(f, exp.data.splits["train"], ctx.cfg.pretrain, exp.stat("future_std"),
                             seed_for(ctx.cfg.seed, "pretrain-batches"))
        ctx.run_steps(self.name, trainer)
        ctx.state["models"]["pretrained"] = f.state_dict()
        ctx.state["logs"][self.name] = trainer.log
