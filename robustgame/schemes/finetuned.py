"""The schemes fine-tuned with MSE from the pre-trained forecaster (SPEC §4): the paper's
baselines Original, Data Added and Random, and the ``oracle`` reference, each on its own
training set."""

from __future__ import annotations

from typing import TYPE_CHECKING

from robustgame.registry import register
from robustgame.schemes.base import SchemeBase

if TYPE_CHECKING:
    from tensordict import TensorDict

    from robustgame.runner.build import Experiment
    from robustgame.runner.context import RunContext

__all__ = ["FinetunedScheme", "Original", "DataAdded", "RandomNoise", "Oracle"]


class FinetunedScheme(SchemeBase):
    """From the pre-trained forecaster, ``finetune.epochs`` epochs of MSE on :meth:`training_set`
    (phase ``finetune_<name>``). A new baseline on its own data only defines ``training_set``."""

    role = "baseline"
    stage = 0

    @property
    def phase_name(self) -> str:
        return f"finetune_{self.name}"

    def run(self, ctx: "RunContext") -> None:
        from robustgame.seeding import seed_for
        from robustgame.schemes.trainers import MSETrainer

        exp = ctx.exp
        f = exp.forecaster(ctx.state["models"]["pretrained"])
        trainer = MSETrainer(f, self.training_set(exp), ctx.cfg.finetune, exp.stat("future_std"),
                             seed_for(ctx.cfg.seed, f"{self.phase_name}-batches"))
        ctx.run_steps(self.phase_name, trainer)
        ctx.state["models"][self.name] = f.state_dict()
        ctx.state["logs"][self.phase_name] = trainer.log


@register("scheme", "original")
class Original(FinetunedScheme):
    """The original training set, nothing added."""

    label, color = "Original", "tab:blue"

    def training_set(self, exp: "Experiment") -> "TensorDict":
        return original_rows(exp)


@register("scheme", "data_added")
class DataAdded(FinetunedScheme):
    """The original set plus ``schemes.n_added`` fresh draws of the training distribution (the
    dataset's ``extra`` split)."""

    label, color = "Data Added", "tab:orange"
    splits = ("extra",)

    def training_set(self, exp: "Experiment") -> "TensorDict":
        from robustgame.datasets.schemes import data_added
        from robustgame.runner.schemes import n_added

        return data_added(original_rows(exp), exp.data.splits["extra"], n_added(exp))


@register("scheme", "random")
class RandomNoise(FinetunedScheme):
    """The original set plus ``schemes.n_added`` copies of training histories with Gaussian noise
    of ``schemes.noise_std`` σ_H (on ``schemes.noise_channels``): the same rows the robust
    schemes' adversaries perturb."""

    label, color = "Random", "tab:green"

    def training_set(self, exp: "Experiment") -> "TensorDict":
        import torch

        from robustgame.datasets.schemes import random_noise
        from robustgame.seeding import seed_for
        from robustgame.runner.schemes import n_added

        cfg, train = exp.cfg, original_rows(exp)
        channels = exp.channels if cfg.schemes.noise_channels == "adversary" else None
        g = torch.Generator().manual_seed(seed_for(cfg.seed, "added-rows"))  # draws the rows as added_rows does
        return random_noise(train.cpu(), n_added(exp), exp.data.normalizer, g, std=cfg.schemes.noise_std,
                            channels=channels).to(train.device)


@register("scheme", "oracle")
class Oracle(FinetunedScheme):
    """Fine-tuned on a draw of the *shifted* distribution (``schemes.oracle``): the headroom,
    how much of the Original-to-oracle gap each scheme closes."""

    role = "reference"
    label, color = "Oracle", "black"

    def training_set(self, exp: "Experiment") -> "TensorDict":
        from robustgame import keys

        return exp.data_ref(exp.cfg.schemes.oracle, "schemes.oracle").select(keys.HISTORY, keys.FUTURE, keys.X0)


def original_rows(exp: "Experiment") -> "TensorDict":
    """The original training set ``[n_train]``: histories, futures and initial states."""
    from robustgame import keys

    return exp.data.splits["train"].select(keys.HISTORY, keys.FUTURE, keys.X0)
