"""The sections of an experiment configuration, as dataclasses (the schema).

:mod:`robustgame.configuration.loader` reads YAML into these and validates them; every field is
documented here, key by key.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

from robustgame.data_ref import DataRef
from robustgame.schemes.options import FinetuneConfig, GameConfig, SelectionConfig, TrainConfig

#: The default ``schemes.run`` and ``evaluation.conditions`` (the paper's), named where the
#: built-in schemes and conditions are
from robustgame.conditions import DEFAULT_CONDITIONS  # noqa: E402
from robustgame.schemes import DEFAULT_SCHEMES  # noqa: E402

__all__ = ["COMPONENT_SECTIONS", "Component", "SchemesConfig", "EvaluationConfig", "EquilibriumConfig",
           "CheckpointConfig", "ExperimentConfig", "to_plain"]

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
class SchemesConfig:
    """The training schemes and the examples they add (design §4).

    Each scheme's own options are in its own section (``finetune``, ``game``, ``pgd``,
    ``random``, ``oracle``, or the section a plugin's scheme names; ``robustgame list scheme``).

    Attributes:
        run: the registered schemes to train (default: the paper's four). Each is trained,
            evaluated on every condition and compared by its role.
        n_added: the number of examples each scheme adds to the original training set
            (``None``: as many as the training set has): Data Added adds ``n_added`` fresh
            draws (the dataset's ``extra`` split), Random ``n_added`` noisy copies of training
            histories, and the robust schemes ``n_added`` copies that their adversary perturbs
            (the same rows Random copies), so every scheme trains on the same number of examples.
    """

    run: list[str] = field(default_factory=lambda: list(DEFAULT_SCHEMES))
    n_added: int | None = None


@dataclass
class EvaluationConfig:
    """Evaluation of every scheme on every test condition.

    Attributes:
        extra: named extra test sets, each a :class:`DataRef` (e.g. ``noisier: {split: ood,
            dataset: {sigma_ood: 0.1, seed: 123}}``), scored and compared like the built-in
            conditions and reported under their names.
        conditions: the registered test conditions to score every scheme on (``robustgame list
            condition``), each with its options in its own section (e.g. ``attack``).
        include_perturbation_penalty: on the Synthetic Adversarial condition, whether the
            per-sample cost keeps 𝒥's −λa‖s_H − s_H^adv‖² term. It is the same for every scheme
            (the same adversary perturbs the same histories), so it changes no ranking and no
            Wilcoxon p-value, but it would shift every mean and so the improvement percentages;
            off by default, so every condition reports the forecaster's cost
            J^C(û) − J^C(u) + λf‖s_F − ŝ_F‖² (which equals 𝒥 on the clean conditions).
        ci: ``"t"`` (Student-t interval of the mean), ``"bootstrap"`` (percentile) or ``"bca"`` (BCa bootstrap).
        bootstrap_samples: resamples for ``ci: bootstrap``.
        alternative: the Wilcoxon test's alternative hypothesis (``two-sided``, or ``less``:
            Robust's costs are lower).
        batch_size: rows per evaluation chunk (memory only; results do not depend on it).
        n_trajectories: OoD examples drawn in ``trajectories.png``.
        figure_conditions: the conditions (and extra test sets) drawn in ``costs.png`` and
            ``differences.png``, in this order (``None``: all of them; the table always has all).
        closed_loop_steps: K, receding-horizon steps of the ``closed_loop`` and
            ``closed_loop_ood`` episodes (``None``: the horizon F). Their per-sample cost is the
            episode's tracking cost of the *true* series minus that of a perfect forecaster
            (the closed-loop regret; with bounds it can be slightly negative, since planning on
            the true future is not the best closed-loop policy); episode i continues test (or
            OoD) example i.
    """

    conditions: list[str] = field(default_factory=lambda: list(DEFAULT_CONDITIONS))
    extra: dict[str, DataRef] = field(default_factory=dict)
    include_perturbation_penalty: bool = False
    ci: Literal["t", "bootstrap", "bca"] = "t"
    bootstrap_samples: int = 10000
    alternative: Literal["two-sided", "less", "greater"] = "two-sided"
    batch_size: int = 4096
    n_trajectories: int = 3
    figure_conditions: list[str] | None = None
    closed_loop_steps: int | None = None


@dataclass
class EquilibriumConfig:
    """The local-Nash check on the final Robust parameters (design §2).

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
        logger: optional torchrl logger besides ``metrics.csv``: ``{type: tensorboard}`` (or
            ``wandb``, ``mlflow``, ``csv``), with optional ``name`` and ``wandb_kwargs`` /
            ``mlflow_kwargs``; it gets every step (each phase on its own step axis), the resolved
            configuration and the final means (:mod:`robustgame.configuration.logger`). The
            backends are extras: ``pip install 'robustgame[tensorboard]'``.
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
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    game: GameConfig = field(default_factory=GameConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    schemes: SchemesConfig = field(default_factory=SchemesConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    equilibrium: EquilibriumConfig = field(default_factory=EquilibriumConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    logger: dict[str, Any] = field(default_factory=dict)
    #: the sections the run's schemes and conditions own (``pgd``, ``attack``, a plugin's), by
    #: name, each an instance of its owner's options dataclass (:mod:`robustgame.options`)
    sections: dict[str, Any] = field(default_factory=dict, repr=False)
    #: where :func:`~robustgame.configuration.loader.load_config` read it from: ``{"config": the
    #: file or None, "overrides": [...]}`` (what the run saves as ``overrides.yaml``)
    origin: ClassVar[dict[str, Any]] = {}

    def to_dict(self) -> dict[str, Any]:
        """Plain data (what ``yaml.safe_dump`` and ``json.dump`` accept); loads back equal.
        The owned sections sit at the top level, beside the driver's."""
        out = to_plain(self)
        out.update(out.pop("sections"))
        return out

    def section(self, name: str) -> Any:
        """The options of the owned section ``name`` (a scheme's or a condition's)."""
        try:
            return self.sections[name]
        except KeyError:
            raise KeyError(f"the configuration has no section {name!r}; sections: {sorted(self.sections)}") from None

    def __getattr__(self, name: str) -> Any:
        # cfg.pgd reads an owned section like a fixed one (only called when no attribute matched)
        sections = self.__dict__.get("sections")
        if sections is not None and name in sections:
            return sections[name]
        raise AttributeError(f"{type(self).__name__!s} has no attribute or section {name!r}")

    @property
    def conditions(self) -> list[str]:
        return list(self.evaluation.conditions)


def to_plain(obj: Any) -> Any:
    """Plain data that the loader reads back as ``obj`` (a literal ``${`` escaped as ``\\${``)."""
    if isinstance(obj, str):
        return obj.replace("${", "\\${")
    if isinstance(obj, Component):
        return obj.to_dict()
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    return obj
