"""The component registry: components are made by *name*, never by import path.

Eight kinds of component exist (:data:`KINDS`). A class or factory joins the registry with
the :func:`register` decorator; :func:`make` builds one from keyword arguments (as read
from a configuration file); :func:`available` lists the names.

Two sources fill the registry, both loaded lazily the first time it is queried:

* the built-in implementations: every public module of ``robustgame.<kind>s`` is imported
  (so adding a file there is all it takes to ship a new component);
* plugins: installed distributions that declare an entry point in the group
  ``robustgame.plugins``. The entry point names a module (imported for its ``@register``
  decorators) or a callable (called with the :class:`Registry`). A plugin that fails to load
  emits a :class:`~robustgame.errors.PluginLoadWarning` naming it; the rest still load.
  ``ROBUSTGAME_NO_PLUGINS=1`` turns plugin loading off.

A configuration file can only *name* registered components: nothing here imports a module
whose name was read from a file.

Example::

    >>> import robustgame as rg
    >>> @rg.register("forecaster", "zeros")
    ... class Zeros: ...
    >>> "zeros" in rg.available("forecaster")
    True
"""

from __future__ import annotations

import difflib
import fnmatch
import importlib
import inspect
import logging
import os
import pkgutil
import threading
import warnings
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any, Callable, Mapping, TypeVar

from robustgame.errors import (
    ConfigError,
    DuplicateComponentError,
    PluginLoadWarning,
    UnknownComponentError,
)

__all__ = ["KINDS", "ENTRY_POINT_GROUP", "ComponentSpec", "Registry", "register", "make", "available", "spec"]

#: The kinds of component, each with its package of built-in implementations.
KINDS: tuple[str, ...] = ("dataset", "forecaster", "adversary", "controller", "solver", "prior", "scheme", "condition")
ENTRY_POINT_GROUP = "robustgame.plugins"
_BUILTIN_PACKAGES = {
    "dataset": "robustgame.datasets",
    "forecaster": "robustgame.forecasters",
    "adversary": "robustgame.adversaries",
    "controller": "robustgame.controllers",
    "solver": "robustgame.solvers",
    "prior": "robustgame.priors",
    "scheme": "robustgame.schemes",
    "condition": "robustgame.conditions",
}

T = TypeVar("T")
log = logging.getLogger("robustgame.registry")


@dataclass(frozen=True)
class ComponentSpec:
    """What the registry knows about one component.

    Attributes:
        kind: one of :data:`KINDS`.
        name: the registered name (lowercase, ``_`` between words).
        factory: the class or function that :func:`make` calls.
        defaults: keyword arguments merged under the caller's.
        source: where it came from: ``"robustgame"``, a plugin's entry-point name, or a module.
    """

    kind: str
    name: str
    factory: Callable[..., Any]
    defaults: Mapping[str, Any] = field(default_factory=dict)
    source: str = ""

    def parameters(self) -> list[str] | None:
        """The keyword arguments the factory accepts, or ``None`` if it takes ``**kwargs``."""
        try:
            sig = inspect.signature(self.factory)
        except (TypeError, ValueError):
            return None
        names = []
        for p in sig.parameters.values():
            if p.kind is p.VAR_KEYWORD:
                return None
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
                names.append(p.name)
        return names


def _suggest(word: str, candidates: list[str]) -> list[str]:
    return difflib.get_close_matches(word, candidates, n=3, cutoff=0.5)


class Registry:
    """A table of :class:`ComponentSpec` keyed by ``(kind, name)``, with lazy loading."""

    def __init__(self, load_builtins: bool = True, load_plugins: bool = True) -> None:
        self._specs: dict[str, dict[str, ComponentSpec]] = {kind: {} for kind in KINDS}
        self._want_builtins = load_builtins
        self._want_plugins = load_plugins
        self._loaded_kinds: set[str] = set()  # kinds whose built-in package has been imported
        self._plugins_loaded = False
        self._loading = False
        self._lock = threading.RLock()
        #: entry-point name -> error message, for plugins that failed to load
        self.failed_plugins: dict[str, str] = {}

    # -- registration -----------------------------------------------------------------
    def register(
        self,
        kind: str,
        name: str,
        *,
        defaults: Mapping[str, Any] | None = None,
        override: bool = False,
        source: str | None = None,
    ) -> Callable[[T], T]:
        """Decorator that registers a class or factory under ``(kind, name)``.

        Raises:
            UnknownComponentError: ``kind`` is not one of :data:`KINDS`.
            DuplicateComponentError: the name is taken and ``override`` is false.
        """
        self._check_kind(kind)
        if not isinstance(name, str) or not name or name != name.strip():
            raise ValueError(f"component name must be a non-empty string without surrounding spaces, got {name!r}")

        def decorator(factory: T) -> T:
            with self._lock:
                table = self._specs[kind]
                if name in table and not override:
                    old = table[name]
                    raise DuplicateComponentError(
                        f"{kind} {name!r} is already registered (by {old.source or old.factory!r}). "
                        f"Choose another name, or pass override=True to replace it on purpose."
                    )
                origin = source or getattr(factory, "__module__", "") or ""
                if name in table:  # override=True: replacing someone's component is never silent
                    old = table[name]
                    log.warning("%s %r from %s replaces the one from %s (override=True)", kind, name,
                                origin or repr(factory), old.source or repr(old.factory))
                table[name] = ComponentSpec(kind, name, factory, dict(defaults or {}), origin)
            return factory

        return decorator

    def unregister(self, kind: str, name: str) -> None:
        """Remove a component (mostly for tests and interactive sessions)."""
        self._check_kind(kind)
        with self._lock:
            self._specs[kind].pop(name, None)

    # -- queries ----------------------------------------------------------------------
    def spec(self, kind: str, name: str) -> ComponentSpec:
        """The :class:`ComponentSpec` of ``(kind, name)``; suggests close names if unknown."""
        self._check_kind(kind)
        self._ensure_loaded(kind)
        table = self._specs[kind]
        if name not in table:
            names = sorted(table)
            close = _suggest(str(name), names)
            hint = f" Did you mean {', '.join(repr(c) for c in close)}?" if close else ""
            failed = (
                f" Plugins that failed to load: {', '.join(sorted(self.failed_plugins))}."
                if self.failed_plugins
                else ""
            )
            raise UnknownComponentError(
                f"no {kind} named {name!r}.{hint} Available {kind}s: {', '.join(names) or '(none)'}. "
                f"Call robustgame.available({kind!r}) to list them, or install the plugin that "
                f"registers it.{failed}"
            )
        return table[name]

    def make(self, kind: str, name: str, **kwargs: Any) -> Any:
        """Build the component ``(kind, name)`` with its defaults updated by ``kwargs``.

        Raises:
            UnknownComponentError: unknown kind or name (the message suggests close ones).
            ConfigError: a keyword the factory does not accept (with the accepted ones).
        """
        s = self.spec(kind, name)
        merged = {**s.defaults, **kwargs}
        accepted = s.parameters()
        if accepted is not None:
            check_config_keys(merged, accepted, f"the arguments of {kind} {name!r}")
        return s.factory(**merged)

    def available(self, kind: str | None = None, pattern: str = "*") -> list[str] | dict[str, list[str]]:
        """Sorted names of one kind matching the ``fnmatch`` ``pattern``.

        With ``kind=None``, a dict from each kind to its sorted names.
        """
        if kind is None:
            return {k: self.available(k, pattern) for k in KINDS}
        self._check_kind(kind)
        self._ensure_loaded(kind)
        return sorted(n for n in self._specs[kind] if fnmatch.fnmatchcase(n, pattern))

    # -- loading ----------------------------------------------------------------------
    def _check_kind(self, kind: str) -> None:
        if kind not in KINDS:
            close = _suggest(str(kind), list(KINDS))
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise UnknownComponentError(
                f"unknown component kind {kind!r}.{hint} Kinds: {', '.join(KINDS)}."
            )

    def _ensure_loaded(self, kind: str) -> None:
        """Import ``kind``'s built-in package the first time that kind is asked for (so asking
        for a controller never imports the datasets' simulators), and the plugins once."""
        if (kind in self._loaded_kinds and self._plugins_loaded) or self._loading:
            return
        with self._lock:
            if (kind in self._loaded_kinds and self._plugins_loaded) or self._loading:
                return
            self._loading = True  # registrations made while loading must not recurse
            try:
                if self._want_builtins and kind not in self._loaded_kinds:
                    _import_submodules(_BUILTIN_PACKAGES[kind])
                self._loaded_kinds.add(kind)
                if not self._plugins_loaded:
                    self._plugins_loaded = True
                    if self._want_plugins and os.environ.get("ROBUSTGAME_NO_PLUGINS", "") not in ("1", "true", "yes"):
                        self.load_plugins()
            finally:
                self._loading = False

    def load_plugins(self) -> None:
        """Load every entry point of the group ``robustgame.plugins`` (once each)."""
        for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
            try:
                obj = ep.load()
                if callable(obj) and not inspect.ismodule(obj):
                    obj(self)
            except (Exception, SystemExit) as exc:  # a broken plugin, even one calling sys.exit, is skipped
                self.failed_plugins[ep.name] = f"{type(exc).__name__}: {exc}"
                warnings.warn(
                    f"robustgame plugin {ep.name!r} ({ep.value}) failed to load and was skipped: "
                    f"{type(exc).__name__}: {exc}",
                    PluginLoadWarning,
                    stacklevel=3,
                )


def _import_submodules(package: str) -> None:
    """Import every public submodule of ``package`` (their ``@register`` calls run)."""
    pkg = importlib.import_module(package)
    for info in pkgutil.iter_modules(pkg.__path__):
        if not info.name.startswith("_"):
            importlib.import_module(f"{package}.{info.name}")


#: The process-wide registry behind :func:`register`, :func:`make` and :func:`available`.
REGISTRY = Registry()


def register(
    kind: str, name: str, *, defaults: Mapping[str, Any] | None = None, override: bool = False
) -> Callable[[T], T]:
    """Register a class or factory as the component ``name`` of ``kind``.

    Args:
        kind: one of :data:`KINDS`: ``"dataset"``, ``"forecaster"``, ``"adversary"``, ``"controller"``,
            ``"solver"``, ``"prior"``, ``"scheme"`` or ``"condition"``.
        name: the name configurations use.
        defaults: keyword arguments used unless :func:`make` is given others.
        override: replace an existing registration instead of raising.
    """
    return REGISTRY.register(kind, name, defaults=defaults, override=override)


def make(kind: str, name: str, **kwargs: Any) -> Any:
    """Build a registered component: ``make("forecaster", "mlp", history=25, ...)``."""
    return REGISTRY.make(kind, name, **kwargs)


def available(kind: str | None = None, pattern: str = "*") -> list[str] | dict[str, list[str]]:
    """Sorted registered names of ``kind`` (``fnmatch`` wildcards in ``pattern``)."""
    return REGISTRY.available(kind, pattern)


def spec(kind: str, name: str) -> ComponentSpec:
    """The :class:`ComponentSpec` registered as ``(kind, name)``."""
    return REGISTRY.spec(kind, name)


def check_config_keys(given: Mapping[str, Any], accepted: list[str], where: str) -> None:
    """Raise :class:`ConfigError` for keys of ``given`` not in ``accepted``, with suggestions."""
    unknown = [k for k in given if k not in accepted]
    if unknown:
        parts = []
        for k in unknown:
            close = _suggest(k, accepted)
            parts.append(f"{k!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise ConfigError(
            f"unknown key(s) {', '.join(parts)} in {where}. Accepted: {', '.join(accepted) or '(none)'}."
        )
