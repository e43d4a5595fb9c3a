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
import types
import typing
from pathlib import Path
from typing import Any, Literal, Mapping, Sequence

import yaml

from robustgame.errors import ConfigError
from robustgame.registry import REGISTRY, check_config_keys
from robustgame.configuration.derived import DERIVED_ARGS
from robustgame.configuration.schema import (  # noqa: F401 - the schema, re-exported
    BASELINES, COMPONENT_SECTIONS, CONDITIONS, INNER_MAX_SCHEMES, LR_SCHEDULES, ROBUST_SCHEMES, SCHEMES, AttackConfig, CheckpointConfig, Component,
    DataRef, EquilibriumConfig, EvaluationConfig, ExperimentConfig, GameConfig, InnerMaxConfig, SchemesConfig,
    SelectionConfig, TrainConfig, to_plain as _to_plain,
)
from robustgame.configuration.yaml_io import dump_config, read_config_file, safe_load  # noqa: F401 - re-exported

# The schema (ExperimentConfig and its sections, SCHEMES, CONDITIONS, ...) is documented in
# robustgame.configuration.schema and importable from here too.
__all__ = [
    "load_config",
    "config_from_dict",
    "parse_overrides",
    "apply_overrides",
    "validate_components",
    "safe_load",
    "read_config_file",
    "dump_config",
]


# -- conversion ---------------------------------------------------------------------------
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


def _check_box(where: str, bound: float | list[float] | None) -> None:
    """A box in units of σ_H: ``None``, a number > 0 or a non-empty list of them (finite numbers
    are checked by the schema; the adversary checks a list's length against its channels)."""
    values = [] if bound is None else bound if isinstance(bound, list) else [bound]
    if isinstance(bound, list) and not bound:
        raise ConfigError(f"{where} must be a number > 0 or one per attacked channel, got an empty list")
    if any(v <= 0 for v in values):
        raise ConfigError(f"{where} must be > 0 (the box |δ| ≤ bound·σ_H), got {bound!r}; "
                          f"null trains against the threat model's adversary.bound")


def _check_semantics(cfg: ExperimentConfig) -> None:
    _check_device(cfg.device)
    from robustgame.runner.schemes import RESERVED_NAMES, scheme_class

    registered = REGISTRY.available("scheme")
    for s in cfg.schemes.run:
        if s not in registered:
            close = difflib.get_close_matches(s, registered, n=1)
            raise ConfigError(f"schemes.run: unknown scheme {s!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
                              + f"; schemes: {registered} (a scheme of your own registers with "
                              f"@robustgame.register('scheme', name))")
        if s in RESERVED_NAMES:
            raise ConfigError(f"schemes.run: {s!r} is the name of one of the run's own phases or models "
                              f"{RESERVED_NAMES}; register the scheme under another name")
        scheme_class(s)  # a SchemeBase with a valid role and stage
    if cfg.pgd.ema_decay is not None and not 0.0 < cfg.pgd.ema_decay < 1.0:
        raise ConfigError(f"pgd.ema_decay must be in (0, 1) (e.g. 0.99, an average over about 100 steps) or null, "
                          f"got {cfg.pgd.ema_decay}")
    if len(set(cfg.schemes.run)) != len(cfg.schemes.run):
        twice = sorted({s for s in cfg.schemes.run if cfg.schemes.run.count(s) > 1})
        raise ConfigError(f"schemes.run names {twice} more than once; list each scheme once")
    for s, options in cfg.schemes.options.items():
        if s not in cfg.schemes.run:
            raise ConfigError(f"schemes.options has options for {s!r}, which is not in schemes.run {cfg.schemes.run}")
        if not isinstance(options, dict):
            raise ConfigError(f"schemes.options.{s} must be a mapping of keyword arguments, got {options!r}")
        accepted = REGISTRY.spec("scheme", s).parameters()
        if accepted is not None:
            check_config_keys(options, accepted, f"schemes.options.{s}")
    if "adversarial" in cfg.evaluation.conditions and "robust" not in cfg.schemes.run:
        raise ConfigError("evaluation.conditions has 'adversarial' (the final adversary of the 'robust' game) but "
                          "schemes.run has no 'robust'; add the scheme or remove the condition")
    if "oracle" in cfg.schemes.run and cfg.schemes.oracle is None:
        raise ConfigError("schemes.run has 'oracle' but schemes.oracle names no training set; set e.g. "
                          "schemes.oracle: {split: ood, dataset: {seed: 1000}} (a draw of the shifted distribution)")
    pgd_schemes = [s for s in cfg.schemes.run if scheme_class(s).needs_bound]
    pgd_names = f"the {' and '.join(map(repr, pgd_schemes))} scheme{'s' if len(pgd_schemes) > 1 else ''}"
    needs_box = [n for n, on in ((pgd_names, bool(pgd_schemes)),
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
    if cfg.pgd.lr_schedule not in LR_SCHEDULES:
        raise ConfigError(f"pgd.lr_schedule: unknown schedule {cfg.pgd.lr_schedule!r}; schedules: {list(LR_SCHEDULES)}")
    _check_box("pgd.bound", cfg.pgd.bound)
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
