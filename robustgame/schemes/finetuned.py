"""The schemes fine-tuned with MSE from the pre-trained forecaster (design §4): the paper's
baselines Original, Data Added and Random, and the ``oracle`` reference, each on its own
training set, all with the ``finetune`` section's settings (a section of the driver's, since
every baseline reads it); Random's noise and the oracle's data are their own sections."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from robustgame.data_ref import DataRef
from robustgame.errors import ConfigError
from robustgame.options import check_ranges
from robustgame.registry import register
from robustgame.schemes.base import SchemeBase
from robustgame.schemes.rows import ADDED_ROWS_SEED, n_added, original_rows
from robustgame.seeding import seed_for

if TYPE_CHECKING:
    from tensordict import TensorDict

    from robustgame.context import ExperimentView, RunView

__all__ = ["FinetunedScheme", "Original", "DataAdded", "RandomNoise", "RandomConfig", "Oracle", "OracleConfig"]


class FinetunedScheme(SchemeBase):
    """From the pre-trained forecaster, ``finetune.epochs`` epochs of MSE on :meth:`training_set`
    (phase ``finetune_<name>``). A new baseline on its own data only defines ``training_set``."""

    role = "baseline"
    stage = 0

    @property
    def phase_name(self) -> str:
        return f"finetune_{self.name}"

    def run(self, ctx: "RunView") -> None:
        from robustgame.schemes.trainers import MSETrainer

        exp = ctx.exp
        f = exp.forecaster(ctx.models["pretrained"])
        trainer = MSETrainer(f, self.training_set(exp), ctx.cfg.finetune, exp.stat("future_std"),
                             seed_for(ctx.cfg.seed, f"{self.phase_name}-batches"))
        ctx.run_steps(self.phase_name, trainer)
        ctx.models[self.name] = f.state_dict()
        ctx.logs[self.phase_name] = trainer.log


@register("scheme", "original")
class Original(FinetunedScheme):
    """The original training set, nothing added."""

    label, color = "Original", "tab:blue"
    headroom = "floor"

    def training_set(self, exp: "ExperimentView") -> "TensorDict":
        return original_rows(exp)


@register("scheme", "data_added")
class DataAdded(FinetunedScheme):
    """The original set plus ``schemes.n_added`` fresh draws of the training distribution (the
    dataset's ``extra`` split)."""

    label, color = "Data Added", "tab:orange"
    splits = ("extra",)

    def training_set(self, exp: "ExperimentView") -> "TensorDict":
        from robustgame.datasets.augment import data_added

        return data_added(original_rows(exp), exp.data.splits["extra"], n_added(exp))


@dataclass
class RandomConfig:
    """The Random scheme's noise (the ``random`` section; its training is ``finetune``'s).

    Attributes:
        noise_std: the noise, in units of the training histories' standard deviation (the
            paper: 1, unit variance on the normalised data).
        noise_channels: ``"all"`` history channels get noise (the paper), or only the
            ``"adversary"`` channels (the ones the adversary may perturb; all channels where the
            dataset has no restriction).
    """

    noise_std: float = 1.0
    noise_channels: Literal["all", "adversary"] = "all"


@register("scheme", "random")
class RandomNoise(FinetunedScheme):
    """The original set plus ``schemes.n_added`` copies of training histories with Gaussian noise
    of ``random.noise_std`` σ_H (on ``random.noise_channels``): the same rows the robust
    schemes' adversaries perturb."""

    label, color = "Random", "tab:green"
    options_class = RandomConfig

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        check_ranges(name, cfg.section(name), non_negative=("noise_std",))

    def training_set(self, exp: "ExperimentView") -> "TensorDict":
        import torch

        from robustgame.datasets.augment import random_noise

        train = original_rows(exp)
        channels = exp.channels if self.options.noise_channels == "adversary" else None
        g = torch.Generator().manual_seed(seed_for(exp.cfg.seed, ADDED_ROWS_SEED))  # the rows added_rows draws
        return random_noise(train.cpu(), n_added(exp), exp.data.normalizer, g, std=self.options.noise_std,
                            channels=channels).to(train.device)


@dataclass
class OracleConfig:
    """The oracle's training set (the ``oracle`` section).

    Attributes:
        data: a :class:`~robustgame.data_ref.DataRef` drawn from the *shifted* distribution
            (e.g. ``{split: ood, dataset: {seed: 1000, n_ood: 4000}}``): fine-tuned like the
            baselines on it, it measures how much of the Original-to-oracle gap each scheme closes.
    """

    data: DataRef | None = None


@register("scheme", "oracle")
class Oracle(FinetunedScheme):
    """Fine-tuned on a draw of the *shifted* distribution (``oracle.data``): the headroom, how
    much of the Original-to-oracle gap each scheme closes."""

    role = "reference"
    label, color = "Oracle", "black"
    headroom = "ceiling"
    options_class = OracleConfig

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        if cfg.section(name).data is None:
            raise ConfigError(f"schemes.run has {name!r} but {name}.data names no training set; set e.g. "
                              f"{name}.data: {{split: ood, dataset: {{seed: 1000}}}} (a draw of the shifted "
                              f"distribution)")

    def data_refs(self) -> dict[str, DataRef]:
        """The data sets this scheme reads, by configuration key (checked before the run)."""
        return {f"{self.name}.data": self.options.data}

    def training_set(self, exp: "ExperimentView") -> "TensorDict":
        from robustgame import keys

        return exp.data_ref(self.options.data, f"{self.name}.data").select(keys.HISTORY, keys.FUTURE, keys.X0)
