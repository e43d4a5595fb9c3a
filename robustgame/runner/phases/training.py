"""The MSE phases: pre-training, and the fine-tuning of the baselines and the oracle."""

from __future__ import annotations

from robustgame.runner.build import seed_for
from robustgame.runner.phases.base import RunContext
from robustgame.runner.schemes import scheme_training_set
from robustgame.runner.train import MSETrainer

__all__ = ["Pretrain", "Finetune"]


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


class Finetune:
    """``finetune_<scheme>``: from the pre-trained forecaster, MSE on the scheme's training set
    (Original: the original set; Data Added: plus ``n_added`` fresh draws; Random: plus
    ``n_added`` noisy copies of training histories; Oracle: a draw of the shifted distribution)."""

    def __init__(self, scheme: str) -> None:
        self.scheme = scheme
        self.name = f"finetune_{scheme}"

    def run(self, ctx: RunContext) -> None:
        exp = ctx.exp
        f = exp.forecaster(ctx.state["models"]["pretrained"])
        td = scheme_training_set(self.scheme, exp)
        trainer = MSETrainer(f, td, ctx.cfg.finetune, exp.stat("future_std"),
                             seed_for(ctx.cfg.seed, f"{self.name}-batches"))
        ctx.run_steps(self.name, trainer)
        ctx.state["models"][self.scheme] = f.state_dict()
        ctx.state["logs"][self.name] = trainer.log
