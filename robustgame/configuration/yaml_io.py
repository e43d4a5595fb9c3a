"""Reading and writing configuration YAML: a safe loader with YAML 1.2 numbers and no aliases.

Configuration files may come from someone else, so they are parsed with a ``yaml.SafeLoader``
(nothing is executed: ``!!python/object`` and every other Python tag is refused). As OmegaConf's
own loader does, it reads ``1e-3`` as a number (YAML 1.2; PyYAML's 1.1 rules need a dot) and
dates as strings. On top of that, aliases are refused (an "alias bomb" of a few KB would
otherwise expand to gigabytes) and a key given twice in one mapping is an error naming both lines.
The loader is ours rather than OmegaConf's because OmegaConf keeps its loader in a private module
whose names changed between 2.3 and 2.4.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Mapping

import yaml

from robustgame.errors import ConfigError

__all__ = ["safe_load", "dump_config", "read_config_file"]

_TIMESTAMP = "tag:yaml.org,2002:timestamp"


class _Loader(yaml.SafeLoader):
    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):  # configurations never need one; refuse it before it expands
            mark = self.peek_event().start_mark
            raise ConfigError(f"YAML aliases (*name) are not allowed in configuration files (line {mark.line + 1}, "
                              f"column {mark.column + 1}); write the value out instead")
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        # a second `game:` section would silently reset every other game key: name both lines
        seen: dict[Any, Any] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if isinstance(key, (str, int, float, bool)) and key in seen:
                raise ConfigError(f"the key {key!r} appears twice in one mapping (line {seen[key].line + 1} and line "
                                  f"{key_node.start_mark.line + 1}); keep one of them (the second would silently "
                                  f"replace the first)")
            seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


# dates stay strings (a run name such as 2026-12-24 must not become a datetime)
_Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != _TIMESTAMP]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(  # YAML 1.2 floats: 1e-3 without a dot, as OmegaConf reads them
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                |\.[0-9_]+(?:[eE][-+][0-9]+)?
                |[-+]?\.(?:inf|Inf|INF)
                |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


class _Dumper(yaml.SafeDumper):
    def ignore_aliases(self, data: Any) -> bool:
        return True


def _represent_str(dumper: yaml.SafeDumper, data: str) -> yaml.ScalarNode:
    # quote a string the loader would read as something else ("1e-3", "true", "12"), so that
    # what is written reads back as the same string
    node = dumper.represent_scalar("tag:yaml.org,2002:str", data)
    try:
        reads_back = yaml.load(data, Loader=_Loader) == data  # noqa: S506 - _Loader is a SafeLoader
    except (yaml.YAMLError, ConfigError):
        reads_back = False
    if not reads_back:
        node.style = "'"
    return node


_Dumper.add_representer(str, _represent_str)


def safe_load(text: str) -> Any:
    """Parse YAML as configuration files are parsed (module docstring); aliases and a key given
    twice in one mapping are a :class:`ConfigError`."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader


def dump_config(data: Mapping[str, Any]) -> str:
    """Plain configuration data as YAML that :func:`safe_load` reads back (no aliases)."""
    return yaml.dump(dict(data), Dumper=_Dumper, sort_keys=False, allow_unicode=True)


def read_config_file(path: str | Path) -> dict[str, Any]:
    """A configuration file's contents as plain data (UTF-8, read by :func:`safe_load`).

    Raises:
        ConfigError: the file is missing, not UTF-8, not valid YAML, empty, or not a mapping.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"configuration file {str(p)!r} does not exist")
    try:
        data = safe_load(p.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p} is not UTF-8 text (byte {exc.start}: {exc.object[exc.start:exc.start + 1]!r}); "
                          f"save it as UTF-8") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {p}: {exc.strerror or exc}") from None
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
