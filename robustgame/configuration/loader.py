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
from robustgame.configuration.logger import check_logger_section
from robustgame.registry import REGISTRY, check_config_keys
from robustgame.configuration.derived import DERIVED_ARGS
from robustgame.configuration.schema import (  # noqa: F401 - the schema, re-exported
    COMPONENT_SECTIONS, CheckpointConfig, Component, DataRef, EquilibriumConfig, EvaluationConfig, ExperimentConfig,
    GameConfig, SchemesConfig, SelectionConfig, TrainConfig, to_plain as _to_plain,
)
from robustgame.options import check_ranges, options_class_of, section_of
from robustgame.configuration.yaml_io import dump_config, read_config_file, safe_load  # noqa: F401 - re-exported

# The schema (ExperimentConfig and its fixed sections) is documented in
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


#: Keys that moved into the section of the scheme that reads them: old key -> where it is now.
MOVED_KEYS: dict[str, str] = {
    "schemes.noise_std": "random.noise_std", "schemes.noise_channels": "random.noise_channels",
    "schemes.oracle": "oracle.data",
    "schemes.options": "a top-level section named after the scheme (e.g. `my_scheme: {beta: 6.0}`)",
    "attack.norms": "attack.members (the ensemble's members: sign and l2 PGD, random_search, transfer)",
}


def _registered_class(kind: str, name: str, where: str) -> type:
    """The class registered as ``(kind, name)``; an unknown name suggests close ones."""
    registered = REGISTRY.available(kind)
    if name not in registered:
        close = difflib.get_close_matches(name, registered, n=1)
        raise ConfigError(f"{where}: unknown {kind} {name!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
                          + f"; {kind}s: {registered} (one of your own registers with "
                          f"@robustgame.register({kind!r}, name); `robustgame list {kind}` shows them)")
    cls = REGISTRY.spec(kind, name).factory
    if not isinstance(cls, type):
        raise ConfigError(f"{kind} {name!r} is registered as {cls!r}, not a class; register the {kind} class")
    return cls


def owned_sections() -> dict[str, tuple[type, list[tuple[str, str]]]]:
    """Every section a registered scheme or condition owns: ``section -> (its options
    dataclass, [(kind, name) of its owners])``; a fixed section of :class:`ExperimentConfig` a
    scheme also reads (``game``) is not among them.

    Raises:
        ConfigError: two classes claim one section with different options.
    """
    from robustgame.conditions.base import ConditionBase
    from robustgame.schemes.base import SchemeBase

    fixed = _fixed_sections()
    out: dict[str, tuple[type, list[tuple[str, str]]]] = {}
    for kind, base in (("scheme", SchemeBase), ("condition", ConditionBase)):
        for name in REGISTRY.available(kind):
            cls = REGISTRY.spec(kind, name).factory
            if not (isinstance(cls, type) and issubclass(cls, base)):
                continue  # refused when a run names it (_check_names), no matter to the others
            section, opts = section_of(cls, name), options_class_of(cls)
            if not dataclasses.fields(opts):
                continue  # a class without options owns no section
            if section in fixed:  # a class may read a driver section as its own (the paper game: `game`)
                if opts is not fixed[section]:
                    raise ConfigError(f"{kind} {name!r} claims section {section!r}, which is the driver's own "
                                      f"({_type_name(fixed[section])}); give {cls.__name__}.section another name")
                continue
            if section in out and out[section][0] is not opts:
                other = out[section][1][0]
                raise ConfigError(f"{kind} {name!r} and {other[0]} {other[1]!r} both claim section {section!r} with "
                                  f"different options ({opts.__name__} vs {out[section][0].__name__}); give one "
                                  f"of them another section")
            out.setdefault(section, (opts, []))[1].append((kind, name))
    return out


def _fixed_sections() -> dict[str, Any]:
    hints = typing.get_type_hints(ExperimentConfig)
    return {f.name: hints[f.name] for f in dataclasses.fields(ExperimentConfig) if f.name != "sections"}


def run_classes(cfg: ExperimentConfig) -> list[tuple[str, str, type]]:
    """``(kind, name, class)`` of every scheme in ``schemes.run`` and condition in
    ``evaluation.conditions``, in that order."""
    return ([("scheme", s, _registered_class("scheme", s, "schemes.run")) for s in cfg.schemes.run]
            + [("condition", c, _registered_class("condition", c, "evaluation.conditions"))
               for c in cfg.evaluation.conditions])


def _check_names(cfg: ExperimentConfig) -> None:
    """Every scheme and condition of the run registered, none twice, no reserved name."""
    from robustgame.conditions.base import ConditionBase
    from robustgame.schemes.base import RESERVED_NAMES, check_scheme_class

    for where, names in (("schemes.run", cfg.schemes.run), ("evaluation.conditions", cfg.evaluation.conditions)):
        if len(set(names)) != len(names):
            twice = sorted({s for s in names if names.count(s) > 1})
            raise ConfigError(f"{where} names {twice} more than once; list each once")
    if not cfg.schemes.run:
        raise ConfigError("schemes.run is empty: name at least one scheme to train (`robustgame list scheme`)")
    for kind, name, cls in run_classes(cfg):
        if kind == "scheme":
            if name in RESERVED_NAMES:
                raise ConfigError(f"schemes.run: {name!r} is the name of one of the run's own phases or models "
                                  f"{RESERVED_NAMES}; register the scheme under another name")
            check_scheme_class(name, cls)
        elif not issubclass(cls, ConditionBase):
            raise ConfigError(f"condition {name!r} is registered as {cls!r}, which is not a subclass of "
                              f"robustgame.conditions.ConditionBase")
    clash = sorted(set(cfg.evaluation.extra) & set(REGISTRY.available("condition")))
    if clash:
        raise ConfigError(f"evaluation.extra: {clash} {'is' if len(clash) == 1 else 'are'} the name of a registered "
                          f"condition; give the extra test set another name")


def _parse_sections(cfg: ExperimentConfig, data: Mapping[str, Any]) -> None:
    """``cfg.sections``: every owned section the file gives, and those the run's schemes and
    conditions read (with their defaults)."""
    owned = owned_sections()
    given = [k for k in data if k not in _fixed_sections()]
    registered = {n for kind in ("scheme", "condition") for n in REGISTRY.available(kind)}
    for k in given:
        if k in owned:
            continue
        if k in registered:  # a scheme or condition without options: say so, not "did you mean"
            value = data[k] if isinstance(data[k], Mapping) else {"": data[k]}
            check_config_keys(value, [], f"section {k!r}")  # "Accepted: (none)": it takes no options
            continue
        hint = next((f" ({old} moved to {new})" for old, new in MOVED_KEYS.items() if old == k), "")
        check_config_keys({k: None}, sorted([*_fixed_sections(), *owned]), "the configuration" + hint)
    used = [s for _, name, cls in run_classes(cfg) for s in (section_of(cls, name), *getattr(cls, "reads_sections", ()))]
    for section in dict.fromkeys([*given, *used]):
        if section in owned:
            value = data.get(section) or {}
            if not isinstance(value, Mapping):
                raise ConfigError(f"section {section!r} must be a mapping of its options, got {value!r}")
            cfg.sections[section] = _dataclass_from(owned[section][0], value, section)


def _check_semantics(cfg: ExperimentConfig) -> None:
    _check_device(cfg.device)
    needs_box = [f"the {name!r} {kind}" for kind, name, cls in run_classes(cfg) if getattr(cls, "needs_bound", False)]
    if needs_box and cfg.adversary.args.get("bound") is None:
        raise ConfigError(f"{' and '.join(needs_box)} need a threat model: set adversary.bound (the box |δ| ≤ "
                          f"bound·σ_H on the adversary's channels, design §6), e.g. adversary.bound=0.05")
    for kind, name, cls in run_classes(cfg):
        cls.check_config(cfg, name)
    read = {s for _, _, cls in run_classes(cfg) for s in getattr(cls, "reads_sections", ())}
    for section in COMPONENT_SECTIONS:
        if getattr(cfg, section) is None or section in read or section in _REQUIRED_COMPONENTS:
            continue
        readers = [f"{k} {n!r}" for k in ("scheme", "condition") for n in REGISTRY.available(k)
                   if section in getattr(REGISTRY.spec(k, n).factory, "reads_sections", ())]
        raise ConfigError(f"a {section!r} section is configured but nothing in this run reads it"
                          + (f" ({', '.join(readers)} would)" if readers else "") + "; add it or remove the section")
    check_ranges("game", cfg.game, positive=("iterations",), non_negative=("lambda_f", "lambda_a"),
                 positive_or_none=("batch_size", "tol"))
    check_ranges("selection", cfg.selection, positive=("every",), non_negative=("attack_steps",))
    for section in ("pretrain", "finetune"):
        check_ranges(section, getattr(cfg, section), positive=("epochs",), non_negative=("lr", "weight_decay"),
                     positive_or_none=("batch_size",))
    check_ranges("evaluation", cfg.evaluation, positive=("batch_size", "bootstrap_samples"))
    _check_figure_conditions(cfg)
    check_ranges("schemes", cfg.schemes, positive_or_none=("n_added",))
    check_ranges("equilibrium", cfg.equilibrium, positive_or_none=("n_samples",))
    check_ranges("checkpoint", cfg.checkpoint, non_negative=("every_s",))
    if cfg.threads is not None and cfg.threads <= 0:
        raise ConfigError(f"threads must be a positive integer or null, got {cfg.threads}")
    if not 0 <= cfg.seed < MAX_SEED:
        raise ConfigError(f"seed must be an integer in [0, 2**32), got {cfg.seed}: larger seeds would wrap around and "
                          f"start the models as a smaller seed does")
    if cfg.checkpoint.every_s <= 0:
        raise ConfigError(f"checkpoint.every_s must be positive (seconds between checkpoints inside a phase; they "
                          f"are also written at every phase's end and on Ctrl-C), got {cfg.checkpoint.every_s}")
    _check_file_name("name", cfg.name)
    check_logger_section(cfg.logger)
    if "name" in cfg.logger:
        _check_file_name("logger.name", cfg.logger.get("name"))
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


def _check_figure_conditions(cfg: ExperimentConfig) -> None:
    shown = cfg.evaluation.figure_conditions
    if shown is None:
        return
    known = list(cfg.evaluation.conditions) + list(cfg.evaluation.extra)
    if not shown:
        raise ConfigError("evaluation.figure_conditions is empty: list the conditions to draw, or leave it out (null) "
                          "for all of them")
    if len(set(shown)) != len(shown):
        raise ConfigError(f"evaluation.figure_conditions names {sorted({c for c in shown if shown.count(c) > 1})} "
                          f"more than once; list each once")
    for name in shown:
        if name not in known:
            check_config_keys({name: None}, known, "evaluation.figure_conditions (the run's conditions and extra "
                                                   "test sets)")


#: Seeds are in [0, MAX_SEED): the generators the run seeds take 32-bit (NumPy) to 64-bit seeds.
MAX_SEED = 2**32


def _check_file_name(key: str, value: Any) -> None:
    """A name that becomes part of a file or folder name: no separators, no ``..``, not hidden."""
    if not isinstance(value, str) or not value.strip() or value in (".", "..") or value.startswith(".") \
            or any(sep in value for sep in ("/", "\\", "\0")):
        raise ConfigError(f"{key} must be a plain name (it becomes part of a file name in the run folder): no '/', "
                          f"'\\' or '..', not empty or hidden; got {value!r}")


#: The component sections every run reads.
_REQUIRED_COMPONENTS = ("dataset", "forecaster", "adversary", "controller", "solver")


def config_from_dict(data: Mapping[str, Any], *, check_components: bool = True) -> ExperimentConfig:
    """Validate plain data (as read from YAML) and return an :class:`ExperimentConfig`.

    The driver's sections are checked against :class:`ExperimentConfig`; every other top-level
    key must be the section of a registered scheme or condition (:func:`owned_sections`).

    Raises:
        ConfigError: an unknown or misspelt key (with a suggestion), a value of the wrong
            type, a missing section, or an inconsistent combination.
        UnknownComponentError: ``check_components`` and a component name that is not
            registered (with a suggestion).
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"a configuration must be a mapping of sections, got {type(data).__name__}")
    if "sections" in data:
        raise ConfigError("'sections' is not a configuration key: put each scheme's or condition's section at the "
                          "top level (e.g. `pgd: {iterations: 300}`)")
    for old, new in MOVED_KEYS.items():
        section, key = old.split(".", 1)
        if isinstance(data.get(section), Mapping) and key in data[section]:
            raise ConfigError(f"{old} has moved: it is now {new}")
    fixed = _fixed_sections()
    cfg = _dataclass_from(ExperimentConfig, {k: v for k, v in data.items() if k in fixed}, "")
    _check_names(cfg)
    _parse_sections(cfg, data)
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
