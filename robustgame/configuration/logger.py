"""The configuration's ``logger`` section: which torchrl logger receives the run's numbers.

``logger: {type: tensorboard}`` (or ``csv``, ``wandb``, ``mlflow``) sends every training
step's numbers (each phase on its own step axis, under ``<phase>/<name>``), the resolved
configuration (as hyperparameters) and the final table's means (``results/<scheme>/<condition>``)
to that logger of :mod:`torchrl.record.loggers`, besides ``metrics.csv``, which is always written.

Keys: ``type``; ``name``, the experiment's name in the logger (default: the run's ``name``);
``wandb_kwargs`` / ``mlflow_kwargs``, passed to that logger. The type is checked when the
configuration is read (:func:`check_logger_section`); that its package is installed is checked
before a run claims its folder (:func:`check_logger_backend`), so a missing backend leaves
nothing behind.
"""

from __future__ import annotations

import importlib.util
import sys
from typing import Any, Mapping

from robustgame.errors import ConfigError

__all__ = ["LOGGER_TYPES", "LOGGER_KEYS", "check_logger_section", "check_logger_backend"]

#: logger type -> (the module it needs, or None; the extra that installs it)
LOGGER_TYPES: dict[str, tuple[str | None, str | None]] = {
    "csv": (None, None),
    "tensorboard": ("tensorboard", "tensorboard"),
    "wandb": ("wandb", "wandb"),
    "mlflow": ("mlflow", "mlflow"),
}
#: the keys of the ``logger`` section, and the type a backend's own keys belong to
LOGGER_KEYS: dict[str, str | None] = {"type": None, "name": None, "wandb_kwargs": "wandb", "mlflow_kwargs": "mlflow"}


def check_logger_section(spec: Mapping[str, Any]) -> None:
    """The section's keys and its ``type`` (a misspelt one gets the close name).

    Raises:
        ConfigError: an unknown key or type, a missing type, or a backend's keys under another type.
    """
    if not spec:
        return
    from robustgame.registry import check_config_keys

    check_config_keys(spec, list(LOGGER_KEYS), "section 'logger'")
    kind = spec.get("type")
    if kind in (None, ""):
        raise ConfigError(f"logger: give its type ({', '.join(LOGGER_TYPES)}), e.g. logger.type=csv, or remove the "
                          f"section (metrics.csv is written without one)")
    if not isinstance(kind, str) or kind not in LOGGER_TYPES:
        from robustgame.registry import _suggest

        close = _suggest(str(kind), list(LOGGER_TYPES))
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"logger.type {kind!r} is not a logger{hint}; one of {', '.join(LOGGER_TYPES)}")
    for key, owner in LOGGER_KEYS.items():
        if owner is not None and key in spec:
            if owner != kind:
                raise ConfigError(f"logger.{key} configures the {owner} logger, but logger.type is {kind!r}; remove it "
                                  f"or set logger.type={owner}")
            if not isinstance(spec[key], Mapping):
                raise ConfigError(f"logger.{key} must be a mapping of keyword arguments, got {spec[key]!r}")


def _installed(module: str) -> bool:
    if module in sys.modules:  # None there: known to be missing (or hidden, as the tests do)
        return sys.modules[module] is not None
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def check_logger_backend(spec: Mapping[str, Any]) -> None:
    """That the configured logger's package is installed.

    Raises:
        ConfigError: it is not (naming the package and the extra that installs it).
    """
    if not spec or spec.get("type") not in LOGGER_TYPES:
        return
    module, extra = LOGGER_TYPES[spec["type"]]
    if module is not None and not _installed(module):
        raise ConfigError(f"logger.type {spec['type']!r} needs the {module!r} package, which is not installed: "
                          f"pip install 'robustgame[{extra}]' (or pip install {module}), or use logger.type=csv, or "
                          f"remove the logger section (metrics.csv is written without one)")
