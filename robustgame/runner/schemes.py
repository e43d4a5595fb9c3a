"""The driver's side of the training schemes (:mod:`robustgame.schemes`): each made from the
configuration with its options, checked, and put in the order the run trains them."""

from __future__ import annotations

from typing import TYPE_CHECKING

from robustgame.errors import ConfigError
from robustgame.options import build_configured, section_of
from robustgame.registry import spec
from robustgame.schemes.base import SchemeBase, check_scheme_class

if TYPE_CHECKING:
    from robustgame.configuration.loader import ExperimentConfig

__all__ = ["build_scheme", "build_schemes", "scheme_class", "options_for"]


def scheme_class(name: str) -> type[SchemeBase]:
    """The class registered as scheme ``name``, checked (an unknown name suggests close ones)."""
    return check_scheme_class(name, spec("scheme", name).factory)


def build_scheme(cfg: "ExperimentConfig", name: str) -> SchemeBase:
    """The scheme ``name``, made with its options (its section of ``cfg``)."""
    cls = scheme_class(name)
    return build_configured(cls, name, options_for(cfg, section_of(cls, name)))


def options_for(cfg: "ExperimentConfig", section: str):
    """The parsed options of ``section``: an owned section, or a fixed one a class reads as its
    own (``game``); ``None`` for a class without options (its defaults)."""
    return cfg.sections[section] if section in cfg.sections else getattr(cfg, section, None)


def build_schemes(cfg: "ExperimentConfig") -> list[SchemeBase]:
    """Every scheme of ``schemes.run`` in the order the run trains them: by ``stage``, then in
    ``schemes.run`` order; each scheme's ``requires`` checked to run before it.

    Raises:
        ConfigError: a required scheme missing or later, or two phases of one name.
    """
    schemes = sorted((build_scheme(cfg, s) for s in cfg.schemes.run), key=lambda s: s.stage)  # stable
    seen: set[str] = set()
    run = {s.name for s in schemes}
    for s in schemes:
        for r in s.requires:
            if r not in run:
                raise ConfigError(f"scheme {s.name!r} reads the model of {r!r}, which is not in schemes.run; add it")
            if r not in seen:
                raise ConfigError(f"scheme {s.name!r} (stage {s.stage}) reads the model of {r!r}, which runs after it; "
                                  f"give {type(s).__name__} a later stage than {r!r}'s")
        seen.add(s.name)
    return schemes
