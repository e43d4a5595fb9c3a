"""Experiment configurations: YAML files composed, interpolated and typed by OmegaConf.

A configuration names registered components (``dataset``, ``forecaster``, ``adversary``,
``controller``, ``solver``, and optionally ``real`` for the real-series test set) by *name*;
every other key of a component section is a keyword argument of that component, checked against
its signature (its name, and its type where annotated) when the file is read, and the arguments
left out are filled in with the component's defaults. The other sections (``pretrain``,
``finetune``, ``game``, ``schemes``, ``evaluation``, ``equilibrium``, ``checkpoint``, and the
sections the schemes and conditions own, :mod:`robustgame.options`) are dataclasses read as
OmegaConf structured configs, so a typo anywhere is an error that suggests the right key, and a
wrong component name suggests the registered one::

    cfg = load_config("arima_quick", ["game.iterations=100", "forecaster.hidden_size=32"])

* a file (or a shipped name, as on the command line) may extend others: ``defaults:
  [arima_quick]`` merges them first, in order, and the file's own keys over them (mappings key by
  key; a component section that names another component replaces the earlier one);
* ``${forecaster.hidden_size}`` takes another key's value (the fixed sections' defaults count),
  resolved when the configuration is read; ``\\${`` is a literal ``${``. Resolvers
  (``${oc.env:X}``) are refused: a file is data;
* overrides ``key.sub=value`` apply after composition, their values read as YAML by the same
  safe loader (so ``1e-3``, ``[1, 2]``, ``null`` and ``true`` mean what they do in the file).

Loading never executes code and never imports a module a file names. Some component arguments
are filled in by the runner from the dataset; they are listed in :data:`DERIVED_ARGS` and may
not be set in a file.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import functools
import inspect
import math
import re
import sys
import types
import typing
from pathlib import Path
from typing import Any, Literal, Mapping, Sequence

import yaml
from omegaconf import MISSING, OmegaConf
from omegaconf import errors as oc

from robustgame.errors import ConfigError
from robustgame.configuration.logger import check_logger_section
from robustgame.registry import REGISTRY, check_config_keys
from robustgame.configuration.derived import DERIVED_ARGS, RUNNER_FILLED
from robustgame.configuration.schema import (  # noqa: F401 - the schema, re-exported
    COMPONENT_SECTIONS, CheckpointConfig, Component, DataRef, EquilibriumConfig, EvaluationConfig, ExperimentConfig,
    GameConfig, SchemesConfig, SelectionConfig, TrainConfig, to_plain as _to_plain,
)
from robustgame.options import check_ranges, options_class_of, section_of
from robustgame.configuration.yaml_io import dump_config, read_config_file, safe_load  # noqa: F401 - re-exported

__all__ = ["load_config", "config_from_dict", "parse_overrides", "apply_overrides", "validate_components",
           "merge_configs", "read_composed", "compose", "shipped_configs", "resolve_config", "safe_load", "read_config_file",
           "dump_config"]

#: the configurations shipped inside the package (top-level ``configs/`` links here in a checkout)
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


def shipped_configs() -> dict[str, Path]:
    """Name (file stem) -> path of every configuration shipped inside the package."""
    return {p.stem: p for p in sorted(CONFIG_DIR.glob("*.yaml"))}


def resolve_config(item: str | Path) -> str:
    """``item`` if it is an existing file, else the shipped configuration of that name
    (``arima_quick`` or ``arima_quick.yaml``); unchanged otherwise (reading it names the error)."""
    p = Path(item)
    if p.is_file():
        return str(item)
    stem = p.stem if p.suffix in (".yaml", ".yml") else p.name
    if stem in shipped_configs() and (p.parent == Path(".") or p.parent.name == "configs"):
        return str(shipped_configs()[stem])
    return str(item)


# -- composition --------------------------------------------------------------------------
def read_composed(path: str | Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A configuration file (or shipped name) composed with the configurations it extends (:func:`compose`)."""
    p = Path(resolve_config(path))
    if p.resolve() in _chain:
        raise ConfigError(f"defaults form a cycle: {' -> '.join(c.name for c in (*_chain, p.resolve()))}; remove one "
                          f"of them")
    return compose(read_config_file(p), p.parent, (*_chain, p.resolve()), str(p))


def compose(data: Mapping[str, Any], folder: Path = Path("."), _chain: tuple[Path, ...] = (),
            where: str = "the configuration") -> dict[str, Any]:
    """``data`` with the configurations its ``defaults`` names (shipped names, or files relative to
    ``folder``) merged under it, in order (:func:`merge_configs`): the later keys win."""
    if "defaults" not in data:
        return dict(data)
    data = dict(data)
    names = data.pop("defaults")
    names = [names] if isinstance(names, str) else names
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ConfigError(f"{where}: defaults must be a list of the configurations it extends (shipped names such "
                          f"as arima_quick, or files relative to it), got {names!r}")
    out: dict[str, Any] = {}
    for name in names:
        out = merge_configs(out, read_composed(folder / name if (folder / name).is_file() else name, _chain))
    return merge_configs(out, data)


def _components_as_mappings(data: Mapping[str, Any]) -> dict[str, Any]:
    return {k: {"name": v} if k in COMPONENT_SECTIONS and isinstance(v, str) else v for k, v in data.items()}


def merge_configs(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """``top`` merged over ``base`` by OmegaConf: mappings key by key, anything else (lists too)
    replaced; a component section of ``top`` naming another component replaces ``base``'s."""
    base, top = _components_as_mappings(base), _components_as_mappings(top)
    for s in COMPONENT_SECTIONS:
        if isinstance(base.get(s), Mapping) and isinstance(top.get(s), Mapping) \
                and top[s].get("name", base[s].get("name")) != base[s].get("name"):
            del base[s]
    return _guard("", lambda: OmegaConf.to_container(OmegaConf.merge(base, top)), {})


# -- typing by OmegaConf --------------------------------------------------------------------
_WORDS = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}
_NODE_WORDS = {"IntegerNode": "an integer", "FloatNode": "a number", "BooleanNode": "true or false",
               "StringNode": "a string", "ListConfig": "a list", "DictConfig": "a mapping"}
_RESOLVER = re.compile(r"(?<!\\)\$\{\s*[A-Za-z_][\w.]*\s*:")


def _schema(tp: Any) -> Any:
    """The annotation OmegaConf types ``tp`` as: a dataclass's twin (:func:`_twin`); ``Literal``
    as its values' type (the choices are checked after, by :func:`_instance`); a union other than
    ``X | None``, a :class:`Component` and anything else OmegaConf cannot type as ``Any``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return typing.Optional[_schema(inner[0])] if len(inner) == 1 else Any
    if origin is Literal:
        return type(args[0]) if len({type(a) for a in args}) == 1 and type(args[0]) in _WORDS else Any
    if origin is list or tp is list:
        return list[_schema(args[0])] if args else list
    if origin is dict or tp is dict:
        return dict[str, _schema(args[1])] if len(args) == 2 else dict
    if dataclasses.is_dataclass(tp) and tp is not Component:
        return _twin(tp)
    return tp if tp in _WORDS else Any


def _as_twin(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return _twin(type(value))(**{f.name: _as_twin(getattr(value, f.name)) for f in dataclasses.fields(value)
                                     if f.init and f.name != "sections"})
    return copy.deepcopy(value)


@functools.cache
def _twin(cls: type, skip: frozenset[str] = frozenset({"sections"})) -> type:
    """The dataclass ``cls`` as OmegaConf can type it (each annotation through :func:`_schema`),
    with the same defaults."""
    hints = typing.get_type_hints(cls)
    fields = []
    for f in dataclasses.fields(cls):
        if f.name in skip or not f.init:
            continue
        factory = f.default_factory if f.default_factory is not dataclasses.MISSING else (
            None if f.default is dataclasses.MISSING else functools.partial(copy.deepcopy, f.default))
        spec = dataclasses.field() if factory is None else dataclasses.field(
            default_factory=lambda factory=factory: _as_twin(factory()))
        fields.append((f.name, _schema(hints[f.name]), spec))
    return dataclasses.make_dataclass(cls.__name__, fields, kw_only=True)


@functools.cache
def _root(sections: tuple[tuple[str, type], ...]) -> type:
    """The twin of :class:`ExperimentConfig` with the owned ``sections`` a file gives."""
    return dataclasses.make_dataclass("ExperimentConfig", [(s, _twin(o)) for s, o in sections],
                                      bases=(_twin(ExperimentConfig),), kw_only=True)


def _leaves(data: Any, prefix: str = "") -> list[tuple[str, Any]]:
    if isinstance(data, Mapping):
        return [x for k, v in data.items() for x in _leaves(v, f"{prefix}.{k}" if prefix else str(k))]
    if isinstance(data, list):
        return [x for i, v in enumerate(data) for x in _leaves(v, f"{prefix}[{i}]")]
    return [(prefix, data)]


def _at(data: Any, key: str) -> Any:
    for part in re.findall(r"[^.\[\]]+", key):
        try:
            data = data[int(part)] if isinstance(data, list) else data[part]
        except (KeyError, IndexError, TypeError, ValueError):
            return None
    return data


def _guard(where: str, fn, data: Any) -> Any:
    """``fn()``, with OmegaConf's errors as :class:`ConfigError` s that say what is wrong where
    in the words of the rest of the configuration's errors (``data``: what was given)."""
    try:
        return fn()
    except OverflowError:  # an integer beyond a float's range, for a float key
        key = next((k for k, v in _leaves(data) if isinstance(v, int) and abs(v) > sys.float_info.max), "")
        raise ConfigError(f"{'.'.join(filter(None, (where, key)))} must be a finite number, got "
                          f"{_at(data, key)!r}") from None
    except oc.OmegaConfBaseException as exc:
        rel = exc.full_key or ""
        key = ".".join(filter(None, (where, rel)))
        given, msg = _at(data, rel), (exc.msg or str(exc)).splitlines()[0]
        if isinstance(exc, oc.MissingMandatoryValue):
            parent, _, name = key.rpartition(".")
            raise ConfigError(f"{parent + ': ' if parent else ''}missing required section or key {name!r}") from None
        if isinstance(exc, oc.ConfigKeyError) and exc.parent_node is not None:
            parent = ".".join(filter(None, (where, rel.rpartition(".")[0])))
            check_config_keys(_at(data, rel.rpartition(".")[0]) or {}, [str(k) for k in exc.parent_node.keys()],
                              f"section {parent!r}" if parent else "the configuration")
        if isinstance(exc, oc.InterpolationKeyError):
            missing = re.findall(r"Interpolation key '(.+?)' not found", msg)[:1] or [""]
            close = difflib.get_close_matches(missing[0], [k for k, _ in _leaves(data)], n=1)
            raise ConfigError(f"{key}: the interpolation {given!r} names no key {missing[0]!r}"
                              + (f" (did you mean {close[0]!r}?)" if close else "")
                              + "; name an existing key, or write \\${ for a literal ${") from None
        if isinstance(exc, oc.ValidationError) and type(exc.child_node).__name__ in _NODE_WORDS:
            raise ConfigError(f"{key} must be {_NODE_WORDS[type(exc.child_node).__name__]}, got {given!r}"
                              + (f" ({msg})" if isinstance(exc, oc.InterpolationResolutionError) else "")) from None
        raise ConfigError(f"{key or 'the configuration'}: {msg}" + (
            f" (in {given!r}; write \\${{ for a literal ${{)" if isinstance(given, str) and "${" in given else "")
        ) from None


def _typed(schema: type, data: Mapping[str, Any], where: str = "") -> dict[str, Any]:
    """``data`` merged into the structured config ``schema`` (its defaults filled in, every value
    converted to its key's type) with its interpolations resolved, as plain data."""
    for key, value in _leaves(data):
        if isinstance(value, str) and _RESOLVER.search(value):
            raise ConfigError(f"{'.'.join(filter(None, (where, key)))}: {value!r} calls a resolver; a configuration "
                              f"is data: only ${{key.sub}} interpolations of its own keys are allowed")

    def merged() -> dict[str, Any]:
        node = OmegaConf.merge(OmegaConf.structured(schema), data)
        OmegaConf.set_readonly(node, True)
        return OmegaConf.to_container(node, resolve=True, throw_on_missing=True)

    return _guard(where, merged, data)


def _fits(value: Any, tp: Any) -> bool:
    """Whether ``value`` has the type ``tp`` of a union's member (OmegaConf 2.3 types no union of
    containers, e.g. ``float | list[float]``)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is list:
        return isinstance(value, list) and all(_fits(v, args[0] if args else Any) for v in value)
    if tp in _WORDS:
        return isinstance(value, (int, float) if tp is float else tp) and (tp is bool or not isinstance(value, bool))
    return True


def _instance(tp: Any, value: Any, where: str) -> Any:
    """``value``, typed by OmegaConf against :func:`_schema` ``(tp)``, as ``tp``: dataclasses made,
    and what OmegaConf does not check checked: ``Literal`` choices, finite numbers, unions."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if value is None or tp is Component:
        return value
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        fit = next((a for a in inner if _fits(value, a)), None)
        if fit is None:
            raise ConfigError(f"{where}: {value!r} matches none of {tp}")
        return _instance(fit, value, where)
    if origin is Literal and value not in args:
        close = difflib.get_close_matches(str(value), [str(c) for c in args], n=1, cutoff=0.4)
        raise ConfigError(f"{where} must be one of {list(args)}, got {value!r}"
                          + (f" (did you mean {close[0]!r}?)" if close else ""))
    if dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp)
        return tp(**{f.name: _instance(hints[f.name], value[f.name], f"{where}.{f.name}" if where else f.name)
                     for f in dataclasses.fields(tp) if f.init and f.name in value})
    if origin is list and args:
        return [_instance(args[0], v, f"{where}[{i}]") for i, v in enumerate(value)]
    if origin is dict and len(args) == 2:
        return {k: _instance(args[1], v, f"{where}.{k}") for k, v in value.items()}
    if tp is float and not math.isfinite(value):  # NaN would pass every "≥ 0" check and fail late
        raise ConfigError(f"{where} must be a finite number, got {value!r}")
    return value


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
                                      f"({fixed[section].__name__}); give {cls.__name__}.section another name")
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


def _check_top_level(data: Mapping[str, Any], owned: Mapping[str, Any]) -> None:
    """Every top-level key a fixed section or an owned one (a mapping); a scheme or condition
    without options says so rather than suggesting a name."""
    fixed = _fixed_sections()
    registered = {n for kind in ("scheme", "condition") for n in REGISTRY.available(kind)}
    for k, v in data.items():
        if k in fixed:
            if dataclasses.is_dataclass(fixed[k]) and fixed[k] is not Component and not isinstance(v, Mapping):
                raise ConfigError(f"{k} must be a mapping of {[f.name for f in dataclasses.fields(fixed[k])]}, got {v!r}")
            continue
        if k in owned:
            if v is not None and not isinstance(v, Mapping):
                raise ConfigError(f"section {k!r} must be a mapping of its options, got {v!r}")
        elif k in registered:  # "Accepted: (none)": it takes no options
            check_config_keys(v if isinstance(v, Mapping) else {"": v}, [], f"section {k!r}")
        else:
            hint = next((f" ({old} moved to {new})" for old, new in MOVED_KEYS.items() if old == k), "")
            check_config_keys({k: None}, sorted([*fixed, *owned]), "the configuration" + hint)


def config_from_dict(data: Mapping[str, Any], *, check_components: bool = True) -> ExperimentConfig:
    """Validate plain data (as read from YAML, interpolations included) and return an
    :class:`ExperimentConfig`.

    The driver's sections are typed against :class:`ExperimentConfig`; every other top-level
    key must be the section of a registered scheme or condition (:func:`owned_sections`).

    Raises:
        ConfigError: an unknown or misspelt key (with a suggestion), a value of the wrong
            type, an interpolation that names no key, a missing section, or an inconsistent
            combination.
        UnknownComponentError: ``check_components`` and a component name that is not
            registered (with a suggestion).
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"a configuration must be a mapping of sections, got {type(data).__name__}")
    data = compose(data)  # `defaults:` names shipped configurations, or files relative to the working directory
    if "sections" in data:
        raise ConfigError("'sections' is not a configuration key: put each scheme's or condition's section at the "
                          "top level (e.g. `pgd: {iterations: 300}`)")
    for old, new in MOVED_KEYS.items():
        section, key = old.split(".", 1)
        if isinstance(data.get(section), Mapping) and key in data[section]:
            raise ConfigError(f"{old} has moved: it is now {new}")
    owned = owned_sections()
    _check_top_level(data, owned)
    data = {k: ({} if k in owned and v is None else v) for k, v in data.items() if k in owned or k in _fixed_sections()}
    given = tuple((k, owned[k][0]) for k in data if k in owned)
    plain = _typed(_root(given), data)
    cfg = _instance(ExperimentConfig, {k: v for k, v in plain.items() if k in _fixed_sections()}, "")
    for k in COMPONENT_SECTIONS:
        comp = plain.get(k)
        setattr(cfg, k, None if comp is None else _component(comp, k))
    _check_names(cfg)
    used = [s for _, name, cls in run_classes(cfg) for s in (section_of(cls, name), *getattr(cls, "reads_sections", ()))]
    for section in dict.fromkeys([k for k, _ in given] + used):
        if section in owned:
            opts = owned[section][0]
            value = plain[section] if section in plain else _typed(_twin(opts), {}, section)
            cfg.sections[section] = _instance(opts, value, section)
    _check_semantics(cfg)
    if check_components:
        validate_components(cfg)
    return cfg


def _component(value: Any, where: str) -> Component:
    if isinstance(value, str):
        return Component(value, {})
    if not isinstance(value, Mapping) or "name" not in value:
        raise ConfigError(f"{where} must be a mapping with a 'name' (a registered component) and its arguments, "
                          f"got {value!r}")
    if not isinstance(value["name"], str):
        raise ConfigError(f"{where}.name must be a string, got {value['name']!r}")
    return Component(value["name"], {str(k): v for k, v in value.items() if k != "name"})


def _plain(v: Any) -> bool:
    if isinstance(v, (list, tuple)):
        return all(_plain(x) for x in v)
    if isinstance(v, dict):
        return all(isinstance(k, str) and _plain(x) for k, x in v.items())
    return v is None or isinstance(v, (bool, int, float, str))


@functools.cache
def _signature_schema(factory: Any, skip: frozenset[str]) -> type | None:
    """A dataclass of the keyword arguments of ``factory`` (not ``skip``): their annotations
    through :func:`_schema`, their defaults where they are plain data."""
    try:
        params = inspect.signature(factory, eval_str=True).parameters
    except Exception:  # noqa: BLE001 - an annotation that does not evaluate: untyped, not refused
        try:
            params = inspect.signature(factory).parameters
        except (TypeError, ValueError):
            return None
    fields = []
    for p in params.values():
        if p.kind not in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) or p.name in skip or p.name == "self":
            continue
        tp = Any if p.annotation is p.empty or isinstance(p.annotation, str) else p.annotation
        d = p.default if p.default is not p.empty and _plain(p.default) else MISSING
        fields.append((p.name, _schema(tp), dataclasses.field(default_factory=functools.partial(copy.deepcopy, d))))
    return dataclasses.make_dataclass(f"{getattr(factory, '__name__', 'component')}Arguments", fields, kw_only=True)


def _component_args(section: str, s: Any, args: dict[str, Any]) -> dict[str, Any]:
    """``args`` typed by the component's signature, with the defaults filled in (not those the
    runner fills when left out: :data:`RUNNER_FILLED`)."""
    schema = _signature_schema(s.factory, DERIVED_ARGS[section])
    if schema is None:
        return args
    names = [f.name for f in dataclasses.fields(schema)]
    given = {k: v for k, v in {**s.defaults, **args}.items() if k in names and (k in args or _plain(v))}
    node = _guard(section, lambda: OmegaConf.merge(OmegaConf.structured(schema), given), given)
    plain, out = _guard(section, lambda: OmegaConf.to_container(node, resolve=True), given), {}
    for k in names:
        if not OmegaConf.is_missing(node, k) and (k in given or k not in RUNNER_FILLED.get(section, ())):
            out[k] = plain[k]
    return {**out, **{k: v for k, v in args.items() if k not in names}}  # a factory's **kwargs: passed on


def validate_components(cfg: ExperimentConfig) -> None:
    """Check every component name against the registry and its arguments against the
    component's signature (names and annotated types), filling in its defaults, before anything
    is built or trained."""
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
        comp.args = _component_args(section, s, comp.args)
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
    rest of the file, so a misspelt key gets the same suggestion as in the file). A value
    replaces the key's (``logger={type: csv}`` the whole section); ``${...}`` in a value is
    resolved with the rest."""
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
                raise ConfigError(f"override {'.'.join(path)}: {'.'.join(path[:i + 1])} is {child!r}, not a section")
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
    """Read a YAML configuration file or a shipped one by name (``"arima_quick"``), or take
    ``data``; compose its ``defaults``, apply the overrides, resolve the interpolations and
    validate it. The result remembers where it came from (:attr:`ExperimentConfig.origin`)."""
    if (path is None) == (data is None):
        raise ValueError("give exactly one of path and data")
    if path is not None:
        data = read_composed(path)
    cfg = config_from_dict(apply_overrides(data, overrides), check_components=check_components)
    cfg.origin = {"config": None if path is None else resolve_config(path), "overrides": list(overrides)}
    return cfg
