"""The options of the built-in training schemes and of model selection, as dataclasses.

Each is the schema of one configuration section: ``pretrain`` and ``finetune``
(:class:`TrainConfig`, :class:`FinetuneConfig`), ``game`` (:class:`GameConfig`: the weights of
𝒥 every scheme and condition is scored with, and the paper game's steps), ``pgd``
(:class:`InnerMaxConfig`) and ``selection`` (:class:`SelectionConfig`). The scheme classes name
the section they own (:attr:`robustgame.options.Configurable.section`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from robustgame.data_ref import DataRef
from robustgame.errors import ConfigError

__all__ = ["TrainConfig", "FinetuneConfig", "GameConfig", "InnerMaxConfig", "SelectionConfig", "LR_SCHEDULES",
           "check_forecaster_steps", "check_schedule_resume"]

#: Learning-rate schedules of the inner-max schemes' forecaster (``pgd.lr_schedule``).
LR_SCHEDULES: tuple[str, ...] = ("constant", "cosine")


def check_forecaster_steps(section: str, o: Any) -> None:
    """The checks of what :class:`~robustgame.schemes.trainers.InnerMaxTrainer` reads from a
    scheme's section ``o`` beyond its ranges: ``ema_decay`` and ``lr_schedule``."""
    if o.ema_decay is not None and not 0.0 < o.ema_decay < 1.0:
        raise ConfigError(f"{section}.ema_decay must be in (0, 1) (e.g. 0.99, an average over about 100 "
                          f"steps) or null, got {o.ema_decay}")
    if o.lr_schedule not in LR_SCHEDULES:
        raise ConfigError(f"{section}.lr_schedule: unknown schedule {o.lr_schedule!r}; schedules: "
                          f"{list(LR_SCHEDULES)}")


def check_schedule_resume(section: str, phase_name: str, old: Any, new: Any, current: dict[str, Any] | None) -> None:
    """Refuse a resume that changes ``iterations`` while a cosine schedule's phase is running."""
    if (new.iterations != old.iterations and new.lr_schedule == "cosine" and current is not None
            and current["phase"] == phase_name):
        raise ConfigError(f"cannot change {section}.iterations while phase {phase_name!r} is running "
                          f"with {section}.lr_schedule=cosine: the schedule is a function of "
                          f"step/iterations, so its learning rate would jump; resume with "
                          f"{section}.iterations={old.iterations}, or start a new run")


@dataclass
class TrainConfig:
    """MSE training (pre-training, and fine-tuning of the baselines).

    Attributes:
        epochs: passes over the training set.
        lr: Adam learning rate.
        batch_size: minibatch size; ``None`` for full-batch steps.
        weight_decay: Adam's L2 weight decay.
    """

    epochs: int = 50
    lr: float = 1e-3
    batch_size: int | None = 256
    weight_decay: float = 0.0


@dataclass
class FinetuneConfig(TrainConfig):
    """MSE fine-tuning of the baselines and the oracle from the pre-trained forecaster (the
    ``finetune`` section): :class:`TrainConfig` with 20 epochs by default."""

    epochs: int = 20


@dataclass
class GameConfig:
    """The robust game (design §1.2, §3).

    Attributes:
        lambda_f, lambda_a: the weights λf and λa of 𝒥.
        iterations: the most solver steps.
        batch_size: ``None`` plays full-batch steps, as the paper does; an integer draws a
            minibatch per step (seeded, so runs and resumed runs repeat).
        tol: stop early once both gradient norms ‖∇θf 𝒥‖ and ‖∇θa 𝒥‖ logged by the solver are
            below it (``None``: always run ``iterations`` steps).
        min_iterations: steps before the ``tol`` criterion is looked at.
        scale_by_std: take the norms of 𝒥 in units of the training data's standard deviations
            (``history_scale``/``future_scale`` of :class:`~robustgame.costs.GameCost`), so that
            channels in different units weigh alike.
    """

    lambda_f: float = 2.0
    lambda_a: float = 2.0
    iterations: int = 500
    batch_size: int | None = None
    tol: float | None = None
    min_iterations: int = 1
    scale_by_std: bool = True


@dataclass
class InnerMaxConfig:
    """The per-sample inner maximisation of the ``robust_pgd`` scheme (design §6.3; Madry et al.).

    Each outer step draws the batch, finds δ* for every added row by ``steps`` projected
    sign-gradient ascent steps on 𝒥 inside the adversary's box (``adversary.bound`` in units of
    σ_H, on the adversary's channels), from a random start, then takes one Adam step of the
    forecaster on 𝒥 at δ* held fixed (Danskin). The original rows stay clean, so with
    ``schemes.n_added = n_train`` the step is on ½(𝒥 clean + 𝒥 attacked).

    Attributes:
        iterations: outer (forecaster) steps.
        lr: the forecaster's Adam learning rate.
        steps: K, ascent steps per outer step.
        step_size: ascent step in units of σ_H (``None``: 2.5·bound/K).
        restarts: random restarts per outer step (each sample keeps its best).
        batch_size: rows per outer step (``None``: full batch).
        lr_schedule: ``constant`` (``lr`` throughout) or ``cosine`` (``lr`` annealed to 0 over
            ``iterations``: lr·½(1 + cos(π t / iterations)) at step t), the usual way to let a
            minibatch or sign-attack objective, noisy to the last step, settle.
        ema_decay: ``None`` (train and keep the iterates themselves) or a decay d in (0, 1): keep an
            exponential moving average of the forecaster's parameters, θ̄ ← d·θ̄ + (1 − d)·θ after
            every step (from θ̄ = θ at the first), and make it what model selection scores and the
            scheme keeps. Weight averaging is the adversarial-training field's usual remedy for
            an iterate that a minibatch, sign-step objective keeps moving (Gowal et al., 2020);
            1/(1 − d) steps is roughly the window it averages over.
        bound: the box the inner maximisation trains against, |δ| ≤ bound·σ_H on the adversary's
            channels, a scalar or one per attacked channel (``None``: the threat model's own
            ``adversary.bound``). Training against a box other than the one the ``attack``
            condition and model selection use is a common variant of adversarial training; the
            threat model, and so every evaluation, stays ``adversary.bound``.
    """

    iterations: int = 300
    lr: float = 1e-3
    steps: int = 7
    step_size: float | None = None
    restarts: int = 1
    batch_size: int | None = None
    lr_schedule: str = "constant"
    ema_decay: float | None = None
    bound: float | list[float] | None = None


@dataclass
class SelectionConfig:
    """Model selection for the game schemes on validation data, never a test set (design §6.5).

    Every ``every`` outer steps (and at the end) the forecaster is scored on ``data`` — its mean
    clean per-sample cost plus, with ``attack_steps > 0``, its mean cost under a short
    per-sample attack — and the best iterate so far is kept; the scheme's final forecaster is
    that iterate. With ``patience``, the game stops after that many checks without improvement.

    Attributes:
        data: the validation set (a split of the training distribution, e.g. a fresh draw of
            ``extra`` under another seed); ``None`` disables selection (the last iterate is kept).
        every: outer steps between checks.
        attack_steps: ascent steps of the validation attack (0: clean cost only).
        patience: checks without improvement before stopping (``None``: never stop early).
    """

    data: DataRef | None = None
    every: int = 25
    attack_steps: int = 10
    patience: int | None = None
