"""The base class of every training scheme: how one of the compared forecasters is trained.

A scheme owns everything about itself: its options (its configuration section), its training,
its diagnostics, the settings a resumed run may change, what it leaves for others (e.g. the
paper game's final adversary, which the ``adversarial`` condition reads), and its label, colour
and training curve in the report. The driver (:mod:`robustgame.runner`) only calls the hooks
below, in order, and never names a scheme.

What a scheme may ask of the run is :class:`~robustgame.context.RunView` (``ctx``) and
:class:`~robustgame.context.ExperimentView` (``ctx.exp``); nothing here imports the driver.

Subclassing
-----------
* a baseline on its own data: subclass :class:`~robustgame.schemes.finetuned.FinetunedScheme`
  and define :meth:`training_set` only;
* a robust scheme that trains like a built-in game: subclass
  :class:`~robustgame.schemes.games.InnerMax` or :class:`~robustgame.schemes.games.PaperGame`
  and define :meth:`training_set`;
* a scheme with its own algorithm: define :meth:`run` (hand a trainer to ``ctx.run_steps``,
  which checkpoints and resumes it bit for bit), and, as it needs them, its options (keyword
  arguments of ``__init__``, or an :attr:`options_class` dataclass), :attr:`resumable`,
  :meth:`check_resume`, :meth:`diagnose` and :meth:`training_curve`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

from robustgame.errors import ConfigError
from robustgame.options import Configurable

if TYPE_CHECKING:
    from tensordict import TensorDict

    from robustgame.context import ExperimentView, RunView

__all__ = ["SchemeBase", "ROLES", "BASELINE", "ROBUST", "REFERENCE", "RESERVED_NAMES", "check_scheme_class"]

#: What a scheme is in the comparison: ``baseline`` (every robust scheme is compared against
#: it), ``robust`` (compared against every baseline), ``reference`` (reported, compared with
#: nothing).
BASELINE, ROBUST, REFERENCE = "baseline", "robust", "reference"
ROLES: tuple[str, ...] = (BASELINE, ROBUST, REFERENCE)

#: Names no scheme may have: the run's own phases (``pretrain``, ``evaluate``, ``diagnostics``)
#: and the pre-trained model every scheme starts from (``pretrained``).
RESERVED_NAMES: tuple[str, ...] = ("pretrain", "pretrained", "evaluate", "diagnostics")


class SchemeBase(Configurable):
    """A training scheme, registered with ``@register("scheme", name)`` (design §4, §6).

    A scheme is a phase of the run: :meth:`run` trains a forecaster, starting (usually) from the
    pre-trained one in ``ctx.models["pretrained"]``, and stores its ``state_dict`` in
    ``ctx.models[self.name]``; the driver then evaluates it on every condition, compares it (by
    :attr:`role`), runs its :meth:`diagnose` and saves it in ``models/<name>.pt``.

    Attributes:
        role: one of :data:`ROLES`.
        label: the name in tables and figures (``None``: the registered name, capitalised).
        color: a matplotlib colour for figures (``None``: one no other scheme uses).
        stage: 0 for schemes that need only the pre-trained forecaster (trained first), 1 for
            those that may read a stage-0 scheme's model; within a stage, ``schemes.run`` order.
        requires: schemes whose models :meth:`run` reads (``ctx.models[name]``); each must be
            in ``schemes.run`` and in an earlier stage, which the driver checks before anything
            runs. An instance may set its own (from its options).
        splits: splits of the run's dataset the scheme trains on beyond ``train`` (e.g.
            ``("extra",)`` for fresh draws of the training distribution).
        needs_bound: whether the scheme needs a threat model (``adversary.bound``).
        resumable: keys of its section (``"iterations"``) that a resumed run may change while
            its phase is not done (``robustgame run --out DIR --resume pgd.iterations=900``).
        headroom: ``"floor"`` or ``"ceiling"`` for the two ends of the headroom scale (how much
            of the gap between them each scheme closes: Original and the oracle), else ``None``.
        section, options_class: its configuration section and options
            (:class:`~robustgame.options.Configurable`); :attr:`options` holds them.
    """

    role: ClassVar[str] = "robust"
    label: ClassVar[str | None] = None
    color: ClassVar[str | None] = None
    stage: ClassVar[int] = 1
    splits: ClassVar[tuple[str, ...]] = ()
    needs_bound: ClassVar[bool] = False
    resumable: ClassVar[tuple[str, ...]] = ()
    headroom: ClassVar[str | None] = None
    requires: tuple[str, ...] = ()

    @property
    def phase_name(self) -> str:
        """The name of the phase that trains this scheme (its checkpoints, logs and timing)."""
        return self.name

    def training_set(self, exp: "ExperimentView") -> "TensorDict":
        """The scheme's training set ``[N]``; the original rows come first."""
        raise NotImplementedError(f"{type(self).__name__} does not define training_set()")

    def run(self, ctx: "RunView") -> None:
        """Train the scheme's forecaster and store it in ``ctx.models[self.name]``."""
        raise NotImplementedError(f"{type(self).__name__} does not define run()")

    def check_resume(self, old: Any, new: Any, current: dict[str, Any] | None) -> None:
        """Refuse a change of :attr:`resumable` options that the scheme's unfinished phase
        cannot take (``old``/``new``: its options before and after; ``current``: the
        checkpointed state of the phase running now, ``{"phase", "trainer", ...}``, or ``None``).

        The driver has already refused the change if this scheme's phase is done, and a
        trainer refuses a total below the steps it took.

        Raises:
            ConfigError: saying why and what to resume with instead.
        """

    def diagnose(self, ctx: "RunView") -> dict[str, Any] | None:
        """A report on the trained scheme, after evaluation (e.g. whether a game's final point
        is an equilibrium), as plain data for ``results.json``'s ``diagnostics``; ``None``:
        nothing to report. Its time counts to the ``diagnostics`` phase."""
        return None

    def training_curve(self, logs: dict[str, Any]) -> dict[str, list[float]] | None:
        """What ``training.png`` plots for this scheme, from its phase's log
        (``logs[self.phase_name]``): ``{"loss": [...]}`` for an MSE curve or ``{"game_cost":
        [...], "validation": [...]}`` for a game; ``None``: nothing. The default reads the
        phase log's ``loss`` or ``game_cost``."""
        log = logs.get(self.phase_name) or {}
        for key in ("game_cost", "loss"):
            if log.get(key):
                return {key: list(log[key])}
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, role={self.role!r})"


def check_scheme_class(name: str, cls: Any) -> type[SchemeBase]:
    """``cls``, checked to be a usable :class:`SchemeBase` registered as ``name``.

    Raises:
        ConfigError: not a subclass, or a role, stage or headroom outside its range.
    """
    if not (isinstance(cls, type) and issubclass(cls, SchemeBase)):
        raise ConfigError(f"scheme {name!r} is registered as {cls!r}, which is not a subclass of "
                          f"robustgame.schemes.SchemeBase; register the class, not a factory function")
    if cls.role not in ROLES:
        raise ConfigError(f"scheme {name!r} has role {cls.role!r}; a scheme's role is one of {ROLES}")
    if not isinstance(cls.stage, int) or isinstance(cls.stage, bool) or cls.stage < 0:
        raise ConfigError(f"scheme {name!r} has stage {cls.stage!r}; a stage is an integer >= 0 (0: needs only the "
                          f"pre-trained forecaster, 1: may read the stage-0 schemes' models)")
    if cls.headroom not in (None, "floor", "ceiling"):
        raise ConfigError(f"scheme {name!r} has headroom {cls.headroom!r}; it is None, 'floor' or 'ceiling'")
    return cls
