"""Options of the configurable kinds (schemes and conditions): one top-level section each.

A registered scheme or condition owns a section of the experiment configuration: the top-level
key :attr:`Configurable.section` (default: its registered name) holds its options. What the
section may contain is a dataclass, :attr:`Configurable.options_class`; a class without one
takes its options as the keyword arguments of its ``__init__``, and the dataclass is derived
from that signature (so a plugin writes ``def __init__(self, beta: float = 6.0)`` and gets a
``beta`` key in its section, type-checked and shown by ``robustgame config``). Several classes
may share one section (``robust_pgd`` and ``robust_pgd_added`` both read ``pgd``) as long as
they agree on its dataclass.

The configuration reader (:mod:`robustgame.configuration`) validates a section against that
dataclass and calls :meth:`Configurable.check_config` for the cross-section checks a class needs
(a threat model, a scheme it reads). Nothing here imports the configuration or the driver.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, ClassVar

from robustgame.errors import ConfigError

__all__ = ["Configurable", "options_class_of", "section_of", "build_configured", "check_ranges"]

_DERIVED: dict[Any, type] = {}  # keyed by the __init__ function: subclasses that inherit it share one


class Configurable:
    """What schemes and conditions share: a section of options and the checks on it.

    Attributes:
        section: the top-level configuration key holding the options (``None``: the registered
            name).
        options_class: a dataclass of the options (``None``: derived from ``__init__``'s
            keyword arguments). With a dataclass, an instance's :attr:`options` is the parsed
            section and ``__init__`` takes no arguments.
        reads_sections: other sections it reads (another class's, or a component section
            such as ``real``): they are parsed with their defaults when it runs.
    """

    section: ClassVar[str | None] = None
    options_class: ClassVar[type | None] = None
    reads_sections: ClassVar[tuple[str, ...]] = ()

    def __init__(self) -> None:
        #: the registered name (set when the object is made from a configuration)
        self.name: str = ""
        #: the parsed section (an instance of :func:`options_class_of` this class)
        self.options: Any = None

    def data_refs(self) -> dict[str, Any]:
        """The :class:`~robustgame.data_ref.DataRef` s this object reads, by configuration key;
        the driver checks their dataset arguments before anything runs."""
        return {}

    def preflight(self, exp: Any) -> None:
        """Build what the run will build from this object's options, on stand-in data shaped
        like the dataset's (``exp``: an :class:`~robustgame.context.ExperimentView` without
        splits), so that an argument only a component can check fails before any data is made."""

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        """Checks across sections that only this class knows (e.g. a threat model it needs).

        Args:
            cfg: the whole experiment configuration, validated key by key already;
                ``cfg.section(cls.section or name)`` is this class's options.
            name: the registered name it runs under.

        Raises:
            ConfigError: saying what is wrong and how to fix it.
        """


def section_of(cls: type, name: str) -> str:
    """The configuration section of the class registered as ``name``."""
    return getattr(cls, "section", None) or name


def options_class_of(cls: type) -> type:
    """The dataclass of ``cls``'s section: its :attr:`~Configurable.options_class`, or one made
    from the keyword arguments of its ``__init__`` (annotations kept; no default: a required key)."""
    explicit = getattr(cls, "options_class", None)
    if explicit is not None:
        if not dataclasses.is_dataclass(explicit):
            raise ConfigError(f"{cls.__name__}.options_class must be a dataclass, got {explicit!r}")
        _check_inherited_options(cls)
        return explicit
    init = cls.__init__
    if init not in _DERIVED:
        sig = inspect.signature(cls.__init__, eval_str=True)  # a plugin's `from __future__ import annotations`
        fields = []
        for p in list(sig.parameters.values())[1:]:  # not self
            if p.kind is p.VAR_KEYWORD:
                raise ConfigError(f"{cls.__name__}.__init__ takes **{p.name}; name each option as a keyword "
                                  f"argument (or give the class an options_class dataclass) so that the "
                                  f"configuration's keys can be checked")
            if p.kind is p.VAR_POSITIONAL:
                continue
            tp = Any if p.annotation is p.empty else p.annotation
            if p.default is p.empty:
                fields.append((p.name, tp))
            else:
                fields.append((p.name, tp, dataclasses.field(default=p.default)))
        _DERIVED[init] = dataclasses.make_dataclass(f"{cls.__name__}Options", fields,
                                                   namespace={"__module__": cls.__module__})
    return _DERIVED[init]


def _check_inherited_options(cls: type) -> None:
    """Refuse a class whose own ``__init__`` takes options while it inherits an ``options_class``
    (the options would be read into the parent's dataclass, and its ``__init__`` never see them)."""
    mro = cls.__mro__
    owner = next(c for c in mro if "options_class" in c.__dict__)
    init_owner = next(c for c in mro if "__init__" in c.__dict__)
    if mro.index(init_owner) < mro.index(owner):
        params = [p for p in list(inspect.signature(init_owner.__init__).parameters)[1:]]
        if params:
            raise ConfigError(f"{cls.__name__}.__init__ takes options {params}, but the class inherits options_class "
                              f"{owner.options_class.__name__} from {owner.__name__}: set options_class = None (its "
                              f"options are then its __init__'s keyword arguments) and, if it shares no section, "
                              f"section = None")


def build_configured(cls: type, name: str, options: Any) -> Any:
    """An instance of ``cls`` registered as ``name``, made with its parsed ``options`` (an
    instance of :func:`options_class_of` ``cls``, or ``None`` for the defaults)."""
    opts_cls = options_class_of(cls)
    if options is None:
        options = opts_cls()
    if getattr(cls, "options_class", None) is not None:
        obj = cls()
    else:
        obj = cls(**{f.name: getattr(options, f.name) for f in dataclasses.fields(options)})
    obj.name = name
    obj.options = options
    return obj


def check_ranges(section: str, options: Any, *, positive: tuple[str, ...] = (), non_negative: tuple[str, ...] = (),
                 positive_or_none: tuple[str, ...] = ()) -> None:
    """Refuse out-of-range numbers in a parsed section, naming the key (``section.key``).

    Args:
        positive: keys that must be > 0; ``non_negative``: ≥ 0; ``positive_or_none``: > 0 or
            ``None`` (e.g. a batch size where ``None`` means the full batch).
    """
    for key in positive:
        value = getattr(options, key)
        if value is None or value <= 0:
            raise ConfigError(f"{section}.{key} must be positive, got {value!r}")
    for key in non_negative:
        value = getattr(options, key)
        if value is None or value < 0:
            raise ConfigError(f"{section}.{key} must be ≥ 0, got {value!r}")
    for key in positive_or_none:
        value = getattr(options, key)
        if value is not None and value <= 0:
            raise ConfigError(f"{section}.{key} must be positive or null, got {value!r}")
