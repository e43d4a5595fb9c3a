"""Experiment configurations: YAML files validated against a schema of dataclasses.

A configuration names registered components (``dataset``, ``forecaster``, ``adversary``,
``controller``, ``solver``, and optionally ``real`` for the real-series test set) by *name*;
every other key of a component section is a keyword argument of that component. The other
sections (``pretrain``, ``finetune``, ``game``, ``schemes``, ``evaluation``, ``equilibrium``,
``checkpoint``) are dataclasses below, so a typo anywhere is an error that suggests the right
key, and a wrong component name suggests the registered one::

    cfg = load_config("configs/arima.yaml", ["game.iterations=100", "forecaster.hidden_size=32"])

Overrides are ``key.sub=value`` with the value parsed as YAML by a safe loader (so ``1e-3``,
``[1, 2]``, ``null`` and ``true`` mean what they do in the file; :func:`safe_load` also reads
``1e-3`` as a number, as YAML 1.2 does). Loading never executes code.

Some component arguments are filled in by the runner from the dataset (sizes, normalisation,
parameters); they are listed in :data:`DERIVED_ARGS` and may not be set in a file.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import inspect
import math
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping, Sequence

import yaml

from robustgame.errors import ConfigError
from robustgame.registry import check_config_keys
from robustgame.runner.derived import DERIVED_ARGS

__all__ = [
    "SCHEMES",
    "BASELINES",
    "CONDITIONS",
    "COMPONENT_SECTIONS",
    "DERIVED_ARGS",
    "Component",
    "TrainConfig",
    "GameConfig",
    "SchemesConfig",
    "EvaluationConfig",
    "EquilibriumConfig",
    "CheckpointConfig",
    "ExperimentConfig",
    "load_config",
    "config_from_dict",
    "parse_overrides",
    "apply_overrides",
    "validate_components",
    "safe_load",
    "read_config_file",
    "dump_config",
]

class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that also reads ``1e-3`` as a float (YAML 1.2; PyYAML's 1.1 rules
    need a dot, ``1.0e-3``, and would silently give the string ``"1e-3"``)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                |\.[0-9_]+(?:[eE][-+][0-9]+)?
                |[-+]?\.(?:inf|Inf|INF)
                |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def _refuse_aliases(self, parent, index):
    # an alias (*name) can expand a few KB into GBs (the "billion laughs"); configurations
    # never need one, so refuse it before anything is composed
    if self.check_event(yaml.AliasEvent):
        mark = self.peek_event().start_mark
        raise ConfigError(f"YAML aliases (*name) are not allowed in configuration files (line {mark.line + 1}, "
                          f"column {mark.column + 1}); write the value out instead")
    return yaml.composer.Composer.compose_node(self, parent, index)


_Loader.compose_node = _refuse_aliases


def safe_load(text: str) -> Any:
    """Parse YAML without executing anything (safe loader), with YAML 1.2 floats; aliases
    (``*name``) are refused with a :class:`ConfigError`."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader


class _NoAliasDumper(yaml.SafeDumper):
    def ignore_aliases(self, data: Any) -> bool:
        return True


def dump_config(data: Mapping[str, Any]) -> str:
    """Plain configuration data as YAML that :func:`safe_load` reads back (no aliases)."""
    return yaml.dump(dict(data), Dumper=_NoAliasDumper, sort_keys=False, allow_unicode=True)


def read_config_file(path: str | Path) -> dict[str, Any]:
    """A configuration file's contents as plain data (safe loader, no aliases, UTF-8).

    Raises:
        ConfigError: the file is missing, not UTF-8, not valid YAML, empty, or not a mapping.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"configuration file {str(p)!r} does not exist")
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p} is not UTF-8 text (byte {exc.start}: {exc.object[exc.start:exc.start + 1]!r}); "
                          f"save it as UTF-8") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {p}: {exc.strerror or exc}") from None
    try:
        data = safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from None
    if data is None:
        raise ConfigError(f"{p} is empty")
    if not isinstance(data, Mapping):
        raise ConfigError(f"{p} must hold a mapping of sections (dataset:, forecaster:, ...), got a "
                          f"{type(data).__name__} ({str(data)[:60]!r})")
    return dict(data)


#: The training schemes: SPEC §4's four in the paper's order, then SPEC §6's ``robust_pgd``
#: (the forecaster trained against the per-sample inner maximisation) and ``oracle`` (trained on
#: data from the shifted distribution, to measure headroom).
SCHEMES: tuple[str, ...] = ("original", "data_added", "random", "robust", "robust_pgd", "oracle")
#: The schemes the robust schemes are compared against.
BASELINES: tuple[str, ...] = ("original", "data_added", "random")
#: The robust schemes: each is compared against every baseline.
ROBUST_SCHEMES: tuple[str, ...] = ("robust", "robust_pgd")
#: Test conditions: the original test set, the OoD set, the final adversary of ``robust`` on the
#: original test set (the paper's Synthetic Adversarial), a fresh per-sample attack on each
#: scheme's frozen forecaster (SPEC §6), and (where configured) windows of real series. Named
#: extra test sets (``evaluation.extra``) come after these.
CONDITIONS: tuple[str, ...] = ("original", "ood", "adversarial", "attack", "real")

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
    """

    run: list[str] = field(default_factory=lambda: list(SCHEMES[:4]))
    n_added: int | None = None
    noise_std: float = 1.0
    noise_channels: Literal["all", "adversary"] = "all"
    oracle: DataRef | None = None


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
    """

    iterations: int = 300
    lr: float = 1e-3
    steps: int = 7
    step_size: float | None = None
    restarts: int = 1
    batch_size: int | None = None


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
    """

    conditions: list[str] = field(default_factory=lambda: ["original", "ood", "adversarial"])
    extra: dict[str, DataRef] = field(default_factory=dict)
    include_perturbation_penalty: bool = False
    ci: Literal["t", "bootstrap"] = "t"
    bootstrap_samples: int = 10000
    alternative: Literal["two-sided", "less", "greater"] = "two-sided"
    batch_size: int = 4096
    n_trajectories: int = 3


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
        threads: ``torch.set_num_threads`` (``None``: torch's default).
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
    threads: int | None = None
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
        return _to_plain(self)

    @property
    def conditions(self) -> list[str]:
        return list(self.evaluation.conditions)


# -- conversion ---------------------------------------------------------------------------
def _to_plain(obj: Any) -> Any:
    if isinstance(obj, Component):
        return obj.to_dict()
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {k: _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_to_plain(v) for v in obj]
    return obj


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Check ``value`` against the annotation ``tp`` (ints are accepted for floats)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(value, option, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{where}: {value!r} matches none of {tp}")
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            close = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1, cutoff=0.4)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"{where} must be one of {list(choices)}, got {value!r}{hint}")
        return value
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {type(value).__name__} {value!r}")
        (item,) = typing.get_args(tp) or (Any,)
        return [_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(value)]
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where} must be a mapping, got {type(value).__name__} {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is not Any:  # dict[str, X]: check every value against X
            return {k: _coerce(v, args[1], f"{where}.{k}") for k, v in value.items()}
        return dict(value)
    if tp is Any:
        return value
    if tp is Component:
        return _component(value, where)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where} must be a mapping of {[f.name for f in dataclasses.fields(tp)]}, got {value!r}")
        return _dataclass_from(tp, value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:  # an int beyond float's range
            raise ConfigError(f"{where} must be a finite number, got {value!r}") from None
        if not math.isfinite(value):  # NaN would pass every "≥ 0" check below and fail late
            raise ConfigError(f"{where} must be a finite number, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: cannot check a value against {_type_name(tp)}")  # pragma: no cover


def _component(value: Any, where: str) -> Component:
    if isinstance(value, str):
        return Component(value, {})
    if not isinstance(value, Mapping) or "name" not in value:
        raise ConfigError(
            f"{where} must be a mapping with a 'name' (a registered component) and its arguments, got {value!r}"
        )
    name = value["name"]
    if not isinstance(name, str):
        raise ConfigError(f"{where}.name must be a string, got {name!r}")
    args = {k: copy.deepcopy(v) for k, v in value.items() if k != "name"}
    for k in args:
        if not isinstance(k, str):
            raise ConfigError(f"{where}: argument names must be strings, got {k!r}")
    return Component(name, args)


def _dataclass_from(cls: type, data: Mapping[str, Any], where: str) -> Any:
    names = [f.name for f in dataclasses.fields(cls)]
    check_config_keys(data, names, f"section {where!r}" if where else "the configuration")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            kwargs[f.name] = _coerce(data[f.name], hints[f.name], f"{where}.{f.name}" if where else f.name)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{where + ': ' if where else ''}missing required section or key {f.name!r}")
    return cls(**kwargs)


def _check_device(device: str) -> None:
    import torch  # torch parses device strings; config files are read before anything else needs it

    try:
        torch.device(device)
    except (RuntimeError, ValueError, TypeError):
        raise ConfigError(f"device {device!r} is not a torch device; use e.g. 'cpu', 'cuda' or 'cuda:0'") from None


def _check_semantics(cfg: ExperimentConfig) -> None:
    _check_device(cfg.device)
    for s in cfg.schemes.run:
        if s not in SCHEMES:
            close = difflib.get_close_matches(s, SCHEMES, n=1)
            raise ConfigError(f"schemes.run: unknown scheme {s!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
                              + f"; schemes: {list(SCHEMES)}")
    if "adversarial" in cfg.evaluation.conditions and "robust" not in cfg.schemes.run:
        raise ConfigError("evaluation.conditions has 'adversarial' (the final adversary of the 'robust' game) but "
                          "schemes.run has no 'robust'; add the scheme or remove the condition")
    if "oracle" in cfg.schemes.run and cfg.schemes.oracle is None:
        raise ConfigError("schemes.run has 'oracle' but schemes.oracle names no training set; set e.g. "
                          "schemes.oracle: {split: ood, dataset: {seed: 1000}} (a draw of the shifted distribution)")
    needs_box = [n for n, on in (("the 'robust_pgd' scheme", "robust_pgd" in cfg.schemes.run),
                                 ("the 'attack' condition", "attack" in cfg.evaluation.conditions)) if on]
    if needs_box and cfg.adversary.args.get("bound") is None:
        raise ConfigError(f"{' and '.join(needs_box)} need a threat model: set adversary.bound (the box |δ| ≤ "
                          f"bound·σ_H on the adversary's channels, SPEC §6), e.g. adversary.bound=0.05")
    clash = sorted(set(cfg.evaluation.extra) & (set(CONDITIONS) | {"closed_loop"}))
    if clash:
        raise ConfigError(f"evaluation.extra: {clash} {'is' if len(clash) == 1 else 'are'} the name of a built-in "
                          f"condition; give the extra test set another name")
    for norm in cfg.attack.norms:
        if norm not in ("sign", "l2"):
            raise ConfigError(f"attack.norms: unknown norm {norm!r}; norms: ['sign', 'l2']")
    if len(set(cfg.schemes.run)) != len(cfg.schemes.run):
        raise ConfigError(f"schemes.run lists a scheme twice: {cfg.schemes.run}")
    for c in cfg.evaluation.conditions:
        if c not in CONDITIONS:
            close = difflib.get_close_matches(c, CONDITIONS, n=1)
            raise ConfigError(f"evaluation.conditions: unknown condition {c!r}"
                              + (f" (did you mean {close[0]!r}?)" if close else "") + f"; conditions: {list(CONDITIONS)}")
    if len(set(cfg.evaluation.conditions)) != len(cfg.evaluation.conditions):
        raise ConfigError(f"evaluation.conditions lists a condition twice: {cfg.evaluation.conditions}")
    if cfg.real is not None and "real" not in cfg.evaluation.conditions:
        raise ConfigError("a 'real' section is configured but 'real' is not in evaluation.conditions; add it or "
                          "remove the section")
    positive = {
        "game.iterations": cfg.game.iterations, "pgd.iterations": cfg.pgd.iterations, "pgd.steps": cfg.pgd.steps,
        "pgd.restarts": cfg.pgd.restarts, "attack.steps": cfg.attack.steps, "attack.restarts": cfg.attack.restarts,
        "selection.every": cfg.selection.every, "selection.attack_steps": cfg.selection.attack_steps,
        "pretrain.epochs": cfg.pretrain.epochs, "finetune.epochs": cfg.finetune.epochs,
        "evaluation.batch_size": cfg.evaluation.batch_size, "evaluation.bootstrap_samples": cfg.evaluation.bootstrap_samples,
    }
    for key, value in positive.items():
        if value < 0 or (value == 0 and key.endswith(("batch_size", "samples", "steps", "restarts", "every"))
                         and key != "selection.attack_steps"):
            raise ConfigError(f"{key} must be positive, got {value}")
    for key, value in (("game.batch_size", cfg.game.batch_size), ("pretrain.batch_size", cfg.pretrain.batch_size),
                       ("finetune.batch_size", cfg.finetune.batch_size), ("schemes.n_added", cfg.schemes.n_added),
                       ("equilibrium.n_samples", cfg.equilibrium.n_samples), ("threads", cfg.threads)):
        if value is not None and value <= 0:
            raise ConfigError(f"{key} must be a positive integer or null, got {value}")
    for key, value in (("game.lambda_f", cfg.game.lambda_f), ("game.lambda_a", cfg.game.lambda_a),
                       ("schemes.noise_std", cfg.schemes.noise_std), ("checkpoint.every_s", cfg.checkpoint.every_s)):
        if value < 0:
            raise ConfigError(f"{key} must be ≥ 0, got {value}")
    if cfg.game.tol is not None and cfg.game.tol <= 0:
        raise ConfigError(f"game.tol must be positive or null, got {cfg.game.tol}")
    for section in COMPONENT_SECTIONS:
        comp = getattr(cfg, section)
        if comp is None:
            continue
        set_derived = sorted(set(comp.args) & DERIVED_ARGS[section])
        if set_derived:
            raise ConfigError(
                f"{section}: {', '.join(repr(k) for k in set_derived)} "
                f"{'is' if len(set_derived) == 1 else 'are'} set by the runner (from the dataset, the models or the "
                f"top-level dtype); remove {'it' if len(set_derived) == 1 else 'them'} from the configuration"
            )


def config_from_dict(data: Mapping[str, Any], *, check_components: bool = True) -> ExperimentConfig:
    """Validate plain data (as read from YAML) and return an :class:`ExperimentConfig`.

    Raises:
        ConfigError: an unknown or misspelt key (with a suggestion), a value of the wrong
            type, a missing section, or an inconsistent combination.
        UnknownComponentError: ``check_components`` and a component name that is not
            registered (with a suggestion).
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"a configuration must be a mapping of sections, got {type(data).__name__}")
    cfg = _dataclass_from(ExperimentConfig, data, "")
    _check_semantics(cfg)
    if check_components:
        validate_components(cfg)
    return cfg


def validate_components(cfg: ExperimentConfig) -> None:
    """Check every component name against the registry and its arguments against the
    component's signature (before anything is built or trained)."""
    from robustgame.registry import spec

    for section, kind in COMPONENT_SECTIONS.items():
        comp = getattr(cfg, section)
        if comp is None:
            continue
        s = spec(kind, comp.name)  # UnknownComponentError with "did you mean" if misspelt
        accepted = s.parameters()
        if accepted is not None:
            allowed = [a for a in accepted if a not in DERIVED_ARGS[section]]
            check_config_keys(comp.args, allowed, f"section {section!r} ({kind} {comp.name!r})")
    opts = cfg.equilibrium.options
    if opts:
        from robustgame.solvers.equilibrium import check_equilibrium

        params = inspect.signature(check_equilibrium).parameters
        if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
            allowed = [n for n in params if n not in ("closure", "min_params", "max_params")]
            check_config_keys(opts, allowed, "equilibrium.options (arguments of robustgame.check_equilibrium)")


# -- overrides ----------------------------------------------------------------------------
def parse_overrides(items: Sequence[str]) -> list[tuple[list[str], Any]]:
    """``["game.iterations=10", ...]`` -> ``[(["game", "iterations"], 10), ...]``."""
    out = []
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key.sub=value (e.g. game.iterations=100)")
        key, raw = item.split("=", 1)
        path = key.strip().split(".")
        if not all(path):
            raise ConfigError(f"override {item!r} has an empty key part; write key.sub=value")
        try:
            value = safe_load(raw) if raw.strip() else None
        except yaml.YAMLError as exc:
            raise ConfigError(f"override {item!r}: the value is not valid YAML ({exc})") from None
        out.append((path, value))
    return out


def apply_overrides(data: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """A copy of ``data`` with ``key.sub=value`` overrides applied (validated later, with the
    rest of the file, so a misspelt key gets the same suggestion as in the file)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"a configuration must be a mapping of sections, got {type(data).__name__} "
                          f"({str(data)[:60]!r})")
    out = copy.deepcopy(dict(data))
    for path, value in parse_overrides(overrides):
        node = out
        for i, part in enumerate(path[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            elif isinstance(child, str) and part in COMPONENT_SECTIONS:
                child = node[part] = {"name": child}
            elif not isinstance(child, dict):
                raise ConfigError(
                    f"override {'.'.join(path)}: {'.'.join(path[:i + 1])} is {child!r}, not a section"
                )
            node = child
        node[path[-1]] = value
    return out


def load_config(
    path: str | Path | None = None,
    overrides: Sequence[str] = (),
    *,
    data: Mapping[str, Any] | None = None,
    check_components: bool = True,
) -> ExperimentConfig:
    """Read a YAML configuration file (or take ``data``), apply overrides and validate it."""
    if (path is None) == (data is None):
        raise ValueError("give exactly one of path and data")
    if path is not None:
        data = read_config_file(path)
    merged = apply_overrides(data, overrides)
    return config_from_dict(merged, check_components=check_components)
