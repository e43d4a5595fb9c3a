"""``robustgame config``: every key of a configuration with its value and its default.

Each line is an override that would reproduce the value (``key.sub=value``), so a line can be
copied onto a command line; the comment says the default, ``default`` where the value is the
default, or that the runner derives the key from the dataset (those may not be set)::

    dataset.n_train=500                # default 4000
    dataset.history_len=25             # default
    forecaster.history_len             # set by the runner (from the dataset)
"""

from __future__ import annotations

import dataclasses
import inspect
import json
from pathlib import Path
from typing import Any, Iterator, Sequence

__all__ = ["describe_config", "config_rows"]

_NO_DEFAULT = object()


def _fmt(v: Any) -> str:
    """A value as the override parser reads it back (JSON is YAML flow style)."""
    if v is _NO_DEFAULT:
        return "(required)"
    if dataclasses.is_dataclass(v) or isinstance(v, dict):  # nested sections (DataRef, extra sets): plain data
        from robustgame.configuration.schema import to_plain as _to_plain

        v = _to_plain(v)
    if isinstance(v, tuple):
        v = list(v)
    if isinstance(v, float) and v == v and v not in (float("inf"), float("-inf")):
        return repr(v)
    if isinstance(v, str):
        from robustgame.configuration.loader import safe_load

        try:
            if safe_load(v) == v and v.strip() == v and v:
                return v  # reads back as the same string: no quotes needed
        except Exception:  # noqa: BLE001 - not plain YAML: quote it
            pass
    try:
        return json.dumps(v)
    except TypeError:
        return repr(v)


def _note(value: Any, default: Any) -> str:
    if default is _NO_DEFAULT:
        return "required"
    return "default" if _same(value, default) else f"default {_fmt(default)}"


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, tuple):
        a = list(a)
    if isinstance(b, tuple):
        b = list(b)
    try:
        return bool(a == b)
    except Exception:  # noqa: BLE001 - arrays and the like: not the same for display
        return False


def _component_rows(section: str, kind: str, comp) -> Iterator[tuple[str, str, str]]:
    from robustgame.registry import spec
    from robustgame.configuration.loader import DERIVED_ARGS

    s = spec(kind, comp.name)
    yield f"{section}.name", _fmt(comp.name), f"{kind} (robustgame list {kind})"
    try:
        params = [p for p in inspect.signature(s.factory).parameters.values()
                  if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self"]
    except (TypeError, ValueError):
        params = []
    for p in params:
        if p.name in DERIVED_ARGS.get(section, ()):
            yield f"{section}.{p.name}", "", "set by the runner (from the dataset and models)"
            continue
        default = s.defaults.get(p.name, _NO_DEFAULT if p.default is p.empty else p.default)
        v = comp.args.get(p.name, default)  # the loader filled in the defaults it could
        yield f"{section}.{p.name}", _fmt(v), _note(v, default) if p.name in comp.args else "default"
    for name, v in comp.args.items():  # a factory taking **kwargs: the given keys still show
        if name not in {p.name for p in params}:
            yield f"{section}.{name}", _fmt(v), "(passed through **kwargs)"


def _field_default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return _NO_DEFAULT


def _section_rows(section: str, opts: Any) -> Iterator[tuple[str, str, str]]:
    """The rows of an owned section (a scheme's or condition's options dataclass)."""
    for g in dataclasses.fields(opts):
        val = getattr(opts, g.name)
        yield f"{section}.{g.name}", _fmt(val), _note(val, _field_default(g))


def config_rows(cfg) -> list[tuple[str, str, str]]:
    """``(key, value, note)`` for every key of an :class:`ExperimentConfig`, in file order."""
    from robustgame.configuration.loader import COMPONENT_SECTIONS, Component

    rows: list[tuple[str, str, str]] = []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if f.name == "sections":  # the owned sections sit at the top level, as in a file
            for section, opts in v.items():
                rows.extend(_section_rows(section, opts))
            continue
        if f.name in COMPONENT_SECTIONS:
            if isinstance(v, Component):
                rows.extend(_component_rows(f.name, COMPONENT_SECTIONS[f.name], v))
            else:
                rows.append((f.name, _fmt(None), "default"))
            continue
        if dataclasses.is_dataclass(v):
            default_obj = f.default_factory() if f.default_factory is not dataclasses.MISSING else None
            for g in dataclasses.fields(v):
                val = getattr(v, g.name)
                d = getattr(default_obj, g.name) if default_obj is not None else _NO_DEFAULT
                rows.append((f"{f.name}.{g.name}", _fmt(val), _note(val, d)))
            continue
        d = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else _NO_DEFAULT)
        rows.append((f.name, _fmt(v), _note(v, d)))
    return rows


def describe_config(path: str | Path, overrides: Sequence[str] = (), only_changed: bool = False) -> str:
    """The text ``robustgame config`` prints: a header, then one ``key=value  # note`` per key.

    Raises the loader's errors (:class:`~robustgame.errors.ConfigError`, ...) for a bad file
    or override.
    """
    from robustgame.configuration.loader import load_config

    cfg = load_config(path, overrides)
    rows = config_rows(cfg)
    if only_changed:
        rows = [r for r in rows if r[2].startswith("default ") or r[2] in ("required",)
                or r[0].endswith(".name")]
    lines = [f"# {path}" + (f" with {' '.join(overrides)}" if overrides else "")]
    width = min(max((len(k) + 1 + len(v) for k, v, _ in rows), default=0), 48)
    for key, value, note in rows:
        text = f"{key}={value}" if value else key
        lines.append(f"{text:<{width}}  # {note}")
    return "\n".join(lines) + "\n"
