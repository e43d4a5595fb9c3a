"""Reading and writing configuration YAML: a safe loader with YAML 1.2 floats and no aliases.

Configuration files may come from someone else: they are parsed with a ``yaml.SafeLoader``
(nothing is executed), aliases and anchors are refused (an "alias bomb" of a few KB would
otherwise expand to gigabytes), a key given twice in one mapping is an error naming both lines
(PyYAML would keep the last), and ``1e-3`` reads as a number, as YAML 1.2 says.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Mapping

import yaml

from robustgame.errors import ConfigError

__all__ = ["safe_load", "dump_config", "read_config_file"]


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


def _mapping_without_duplicates(self, node, deep=False):
    # PyYAML keeps the last of two equal keys without a word: a second `game:` section would
    # silently reset every other game key to its default. A configuration never means that.
    seen: dict[Any, Any] = {}
    for key_node, _ in node.value:
        key = self.construct_object(key_node, deep=True)
        try:
            first = seen.get(key)
        except TypeError:  # an unhashable key: PyYAML's own error follows
            break
        if first is not None:
            raise ConfigError(f"the key {key!r} appears twice in one mapping (line {first.line + 1} and line "
                              f"{key_node.start_mark.line + 1}); keep one of them (the second would silently "
                              f"replace the first)")
        seen[key] = key_node.start_mark
    return yaml.SafeLoader.construct_mapping(self, node, deep=deep)


_Loader.construct_mapping = _mapping_without_duplicates


def safe_load(text: str) -> Any:
    """Parse YAML without executing anything (safe loader), with YAML 1.2 floats; aliases
    (``*name``) and a key given twice in one mapping are refused with a :class:`ConfigError`."""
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
    except ConfigError as exc:  # an alias or a key given twice: say which file
        raise ConfigError(f"{p}: {exc}") from None
    if data is None:
        raise ConfigError(f"{p} is empty")
    if not isinstance(data, Mapping):
        raise ConfigError(f"{p} must hold a mapping of sections (dataset:, forecaster:, ...), got a "
                          f"{type(data).__name__} ({str(data)[:60]!r})")
    return dict(data)
