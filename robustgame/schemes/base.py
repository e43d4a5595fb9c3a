"""The base class of every training scheme: how one of the compared forecasters is trained."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

if TYPE_CHECKING:  # the runner imports the schemes, never the other way round at import time
    from tensordict import TensorDict

    from robustgame.runner.build import Experiment
    from robustgame.runner.context import RunContext

__all__ = ["SchemeBase", "ROLES"]

#: What a scheme is in the comparison: ``baseline`` (every robust scheme is compared against
#: it), ``robust`` (compared against every baseline), ``reference`` (reported, compared with
#: nothing; the built-in ``oracle`` is also the end of the headroom scale).
ROLES: tuple[str, ...] = ("baseline", "robust", "reference")


class SchemeBase:
    """A training scheme of the runner (SPEC §4, §6), registered with ``@register("scheme", name)``.

    A scheme is a phase of the run: :meth:`run` trains a forecaster, starting (usually) from the
    pre-trained one in ``ctx.state["models"]["pretrained"]``, and stores its ``state_dict`` in
    ``ctx.state["models"][self.name]``; the runner then evaluates it on every condition, compares
    it (by :attr:`role`) and saves it in ``models/<name>.pt``. The runner sets :attr:`name` to
    the registered name; the keyword arguments of the constructor are the scheme's options
    (``schemes.options.<name>`` in a configuration).

    A step-wise scheme hands a trainer to ``ctx.run_steps(phase_name, trainer)``, which
    checkpoints it and resumes it bit for bit; the built-in schemes show how
    (:mod:`robustgame.schemes.finetuned`, :mod:`robustgame.schemes.games`).

    Attributes:
        role: one of :data:`ROLES`.
        label: the name in tables and figures (``None``: the registered name, capitalised).
        color: a matplotlib colour for figures (``None``: one no other scheme uses).
        stage: 0 for schemes that need only the pre-trained forecaster (the MSE fine-tuned
            ones, trained first), 1 for those that may read a stage-0 scheme's model (the games);
            within a stage the built-in schemes run in their own order, the others in
            ``schemes.run`` order.
        requires: schemes whose models :meth:`run` reads (``ctx.state["models"][name]``); each
            must be in ``schemes.run`` and run before this one (an earlier stage), which the
            runner checks before anything runs. An instance may set its own (from its options).
        splits: splits of the run's dataset the scheme trains on beyond ``train`` (e.g.
            ``("extra",)`` for fresh draws of the training distribution).
        needs_bound: whether the scheme needs a threat model (``adversary.bound``).
    """

    role: ClassVar[str] = "robust"
    label: ClassVar[str | None] = None
    color: ClassVar[str | None] = None
    stage: ClassVar[int] = 1
    splits: ClassVar[tuple[str, ...]] = ()
    needs_bound: ClassVar[bool] = False
    requires: tuple[str, ...] = ()

    def __init__(self) -> None:
        # a scheme with options takes them as keyword arguments of its own __init__; the
        # configuration's keys are checked against that signature (schemes.options.<name>)
        self.name: str = ""

    @property
    def phase_name(self) -> str:
        """The name of the phase that trains this scheme (its checkpoints, logs and timing)."""
        return self.name

    def training_set(self, exp: "Experiment") -> "TensorDict":
        """The scheme's training set ``[N]``; the original rows come first."""
        raise NotImplementedError(f"{type(self).__name__} does not define training_set()")

    def run(self, ctx: "RunContext") -> None:
        """Train the scheme's forecaster and store it in ``ctx.state["models"][self.name]``."""
        raise NotImplementedError(f"{type(self).__name__} does not define run()")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, role={self.role!r})"
