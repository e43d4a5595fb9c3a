"""The sections of an experiment configuration, as dataclasses (the schema).

:mod:`robustgame.configuration.loader` reads YAML into these and validates them; every field is
documented here, key by key.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = ["SCHEMES", "BASELINES", "ROBUST_SCHEMES", "INNER_MAX_SCHEMES", "CONDITIONS", "COMPONENT_SECTIONS", "Component", "TrainConfig",
           "GameConfig", "SchemesConfig", "DataRef", "InnerMaxConfig", "AttackConfig", "SelectionConfig",
           "EvaluationConfig", "EquilibriumConfig", "CheckpointConfig", "ExperimentConfig", "to_plain"]


#: The built-in training schemes (:mod:`robustgame.schemes`; any registered scheme may run), in
#: the order of the tables: SPEC §4's four in the paper's order, then SPEC §6's ``robust_pgd``
#: (the forecaster trained against the per-sample inner maximisation), ``robust_pgd_added`` (the
#: same, with Data Added's fresh draws as the rows it attacks) and ``oracle`` (trained on data
#: from the shifted distribution, to measure headroom).
SCHEMES: tuple[str, ...] = ("original", "data_added", "random", "robust", "robust_pgd", "robust_pgd_added", "oracle")
#: The schemes the robust schemes are compared against.
BASELINES: tuple[str, ...] = ("original", "data_added", "random")
#: The robust schemes: each is compared against every baseline.
ROBUST_SCHEMES: tuple[str, ...] = ("robust", "robust_pgd", "robust_pgd_added")
#: The robust schemes trained against the per-sample inner maximisation (the ``pgd`` section).
INNER_MAX_SCHEMES: tuple[str, ...] = ("robust_pgd", "robust_pgd_added")
#: Learning-rate schedules of the inner-max schemes' forecaster (``pgd.lr_schedule``).
LR_SCHEDULES: tuple[str, ...] = ("constant", "cosine")
#: Test conditions: the original test set, the OoD set, the final adversary of ``robust`` on the
#: original test set (the paper's Synthetic Adversarial), a fresh per-sample attack on each
#: scheme's frozen forecaster (SPEC §6), (where configured) windows of real series, and the
#: closed-loop episodes on continued test and OoD series (:mod:`robustgame.envs`). Named
#: extra test sets (``evaluation.extra``) come after these.
CONDITIONS: tuple[str, ...] = ("original", "ood", "adversarial", "attack", "real", "closed_loop", "closed_loop_ood")

#: Section name -> registry kind, for the sections that name a component.
COMPONENT_SECTIONS: dict[str, str] = {
    "dataset": "dataset",
    "real": "dataset",
    "forecaster": "forecaster",
    "adversary": "adversary",
    "controller": "controller",
    "solver": "solver",
}

@dataclass
class Component:
    """A registered component: its ``name`` and the keyword arguments it is made with."""

    name: str
    args: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, **copy.deepcopy(self.args)}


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
class GameConfig:
    """The robust game (SPEC §1, §3).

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
class SchemesConfig:
    """The training schemes and the added examples (SPEC §4).

    Attributes:
        run: schemes to train (default: the paper's four); the ``adversarial`` condition needs
            ``robust``, and ``oracle`` needs :attr:`oracle`.
        n_added: the number of examples each of Data Added, Random and Robust adds to the
            original training set (``None``: as many as the training set has). Data Added adds
            ``n_added`` fresh draws (the dataset's ``extra`` split), Random adds ``n_added``
            noisy copies of training histories, and Robust plays the game on the training set
            together with ``n_added`` copies of training histories that the adversary perturbs
            (the same rows Random copies), so every scheme trains on the same number of examples.
        noise_std: the Random scheme's noise, in units of the training histories' standard
            deviation (SPEC: 1, unit variance on the normalised data).
        noise_channels: ``"all"`` history channels get noise (SPEC), or only the ``"adversary"``
            channels (the ones the adversary may perturb; all channels where the dataset has no
            restriction).
        oracle: the training set of the ``oracle`` scheme, a :class:`DataRef` drawn from the
            shifted distribution (e.g. ``{split: ood, dataset: {seed: 1000, n_ood: 4000}}``):
            fine-tuned like the baselines on it, it measures how much of the Original-to-oracle
            gap each scheme closes.
        options: per scheme of ``run``, the keyword arguments it is made with (a scheme of your
            own may take some; the built-in ones read their sections: ``game``, ``pgd``, ...).
    """

    run: list[str] = field(default_factory=lambda: list(SCHEMES[:4]))
    n_added: int | None = None
    noise_std: float = 1.0
    noise_channels: Literal["all", "adversary"] = "all"
    oracle: DataRef | None = None
    options: dict[str, dict[str, Any]] = field(default_factory=dict)


@dataclass
class DataRef:
    """A split of the run's dataset, optionally made with other dataset arguments: the one
    mechanism behind extra test sets, the validation set and the oracle's training set::

        {split: ood, dataset: {sigma_ood: 0.1, seed: 123}}

    Attributes:
        split: a split name of the dataset (``train``, ``test``, ``ood``, ``extra``, ...).
        dataset: arguments that override the ``dataset`` section's for this set (e.g. another
            ``seed`` for a fresh draw, another noise level); ``{}``: the run's own dataset.
    """

    split: str
    dataset: dict[str, Any] = field(default_factory=dict)


@dataclass
class InnerMaxConfig:
    """The per-sample inner maximisation of the ``robust_pgd`` scheme (SPEC §6; Madry et al.).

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
class AttackConfig:
    """The ``attack`` condition: a fresh per-sample attack on each scheme's frozen forecaster,
    on the original test set, under the run's threat model (box ``adversary.bound``·σ_H on the
    adversary's channels, −λa‖δ/σ_H‖² inside it). An ensemble: every norm in ``norms``, each
    with ``restarts`` random starts of ``steps`` steps; each sample keeps its worst case.

    Attributes:
        steps: ascent steps per start.
        restarts: random starts per norm.
        norms: ``sign`` (ℓ∞ steepest ascent) and/or ``l2`` steps.
        step_size: in units of σ_H (``None``: 2.5·bound/steps).
    """

    steps: int = 50
    restarts: int = 2
    norms: list[str] = field(default_factory=lambda: ["sign", "l2"])
    step_size: float | None = None


@dataclass
class SelectionConfig:
    """Model selection for the game schemes on validation data, never a test set (SPEC §6).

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


@dataclass
class EvaluationConfig:
    """Evaluation of every scheme on every test condition.

    Attributes:
        extra: named extra test sets, each a :class:`DataRef` (e.g. ``noisier: {split: ood,
            dataset: {sigma_ood: 0.1, seed: 123}}``), scored and compared like the built-in
            conditions and reported under their names.
        conditions: test conditions, a subset of :data:`CONDITIONS`. ``real`` is the dataset's
            ``"real"`` split (the ARIMA dataset's windows of real series), or the ``real``
            section's dataset where one is configured.
        include_perturbation_penalty: on the Synthetic Adversarial condition, whether the
            per-sample cost keeps 𝒥's −λa‖s_H − s_H^adv‖² term. It is the same for every scheme
            (the same adversary perturbs the same histories), so it changes no ranking and no
            Wilcoxon p-value, but it would shift every mean and so the improvement percentages;
            off by default, so every condition reports the forecaster's cost
            J^C(û) − J^C(u) + λf‖s_F − ŝ_F‖² (which equals 𝒥 on the clean conditions).
        ci: ``"t"`` (Student-t interval of the mean) or ``"bootstrap"`` (percentile bootstrap).
        bootstrap_samples: resamples for ``ci: bootstrap``.
        alternative: the Wilcoxon test's alternative hypothesis (``two-sided``, or ``less``:
            Robust's costs are lower).
        batch_size: rows per evaluation chunk (memory only; results do not depend on it).
        n_trajectories: OoD examples drawn in ``trajectories.png``.
        closed_loop_steps: K, receding-horizon steps of the ``closed_loop`` and
            ``closed_loop_ood`` episodes (``None``: the horizon F). Their per-sample cost is the
            episode's tracking cost of the *true* series minus that of a perfect forecaster
            (the closed-loop regret; with bounds it can be slightly negative, since planning on
            the true future is not the best closed-loop policy); episode i continues test (or
            OoD) example i.
    """

    conditions: list[str] = field(default_factory=lambda: ["original", "ood", "adversarial"])
    extra: dict[str, DataRef] = field(default_factory=dict)
    include_perturbation_penalty: bool = False
    ci: Literal["t", "bootstrap"] = "t"
    bootstrap_samples: int = 10000
    alternative: Literal["two-sided", "less", "greater"] = "two-sided"
    batch_size: int = 4096
    n_trajectories: int = 3
    closed_loop_steps: int | None = None


@dataclass
class EquilibriumConfig:
    """The local-Nash check on the final Robust parameters (SPEC §2).

    Attributes:
        enabled: run it at all.
        n_samples: rows of the game's training set it is run on (``None``: all); the check
            needs Hessian-vector products, so a subsample keeps it to seconds.
        options: keyword arguments of :func:`robustgame.check_equilibrium` (tolerances,
            Lanczos iterations, ...).
    """

    enabled: bool = True
    n_samples: int | None = 512
    options: dict[str, Any] = field(default_factory=dict)


@dataclass
class CheckpointConfig:
    """Checkpoints (always written at phase boundaries and on Ctrl-C).

    Attributes:
        every_s: seconds between checkpoints inside a phase.
    """

    every_s: float = 300.0


@dataclass
class ExperimentConfig:
    """A whole experiment: see the shipped files in ``configs/`` for annotated examples.

    Attributes:
        name: a label for tables and logs.
        seed: seeds torch, NumPy and Python's ``random``, and the dataset unless it sets its own.
        device: torch device of the models and data.
        dtype: ``float32`` or ``float64`` for data and models.
        threads: ``torch.set_num_threads`` for the run (default 1; ``None``: torch's default, one
            per core). One thread, because on a shared 2-core machine a second thread makes every
            small operation wait for a busy core: ``mpc_native`` at N = 1000 took 54 ms with one
            thread and 2 s (up to 7 s) with two (``benchmarks/results/game.md``).
        dataset, forecaster, adversary, controller, solver: registered components.
        real: optional separate dataset for the ``real`` test condition (its ``"test"`` split,
            else its first); without it, ``real`` is the main dataset's ``"real"`` split.
        logger: optional torchrl logger for per-step metrics besides ``metrics.csv``:
            ``{type: tensorboard}`` (or ``wandb``, ``mlflow``, ``csv``; other keys go to it).
    """

    dataset: Component
    forecaster: Component
    adversary: Component
    controller: Component
    solver: Component
    name: str = "experiment"
    seed: int = 0
    device: str = "cpu"
    dtype: Literal["float32", "float64"] = "float32"
    threads: int | None = 1
    real: Component | None = None
    pretrain: TrainConfig = field(default_factory=TrainConfig)
    finetune: TrainConfig = field(default_factory=lambda: TrainConfig(epochs=20))
    game: GameConfig = field(default_factory=GameConfig)
    pgd: InnerMaxConfig = field(default_factory=InnerMaxConfig)
    attack: AttackConfig = field(default_factory=AttackConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    schemes: SchemesConfig = field(default_factory=SchemesConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    equilibrium: EquilibriumConfig = field(default_factory=EquilibriumConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    logger: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (what ``yaml.safe_dump`` and ``json.dump`` accept); loads back equal."""
        return to_plain(self)

    @property
    def conditions(self) -> list[str]:
        return list(self.evaluation.conditions)


def to_plain(obj: Any) -> Any:
    if isinstance(obj, Component):
        return obj.to_dict()
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    return obj
