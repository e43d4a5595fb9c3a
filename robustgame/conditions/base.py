"""The base class of every evaluation condition: how one test of the trained forecasters is made.

The evaluation phase (:mod:`robustgame.runner.phases.evaluate`) calls, for each condition of
``evaluation.conditions`` in order: :meth:`~ConditionBase.prepare` once (what every scheme
shares); :meth:`~ConditionBase.prepare_schemes` once, with every scheme's frozen forecaster
(what a condition needs of all of them together, e.g. an attack transferred between schemes);
then for each scheme :meth:`~ConditionBase.inputs` (its own, e.g. an attack on its frozen
forecaster) and :meth:`~ConditionBase.score` (the per-sample cost ``[N]``); at the end
:meth:`~ConditionBase.report` (what it says about itself, into ``results.json``). It never
names a condition. What a condition may ask of the run is :class:`~robustgame.context.RunView`.

Subclassing
-----------
* a clean test set: define :meth:`prepare` (return the set through
  :func:`~robustgame.scoring.prepare_condition`, which caches the truth's plan cost);
* a corruption of the histories every scheme sees alike (sensor dropout, noise): also in
  :meth:`prepare`, setting ``history_adv`` ``[N, H, p]``, which :meth:`score` then forecasts from;
* a per-scheme attack: :meth:`inputs`, returning the prepared set with this scheme's
  ``history_adv``;
* a cost other than 𝒥's reported terms (closed-loop regret): :meth:`score`.

Options are keyword arguments of ``__init__`` (or an :attr:`options_class` dataclass) and sit
in the condition's own top-level section (:mod:`robustgame.options`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.options import Configurable
from robustgame.scoring import per_sample_costs, prepare_condition

if TYPE_CHECKING:
    from robustgame.context import RunView

__all__ = ["ConditionBase", "prepared_split", "ORIGINAL_SPLIT", "first_shifted"]

#: The split of the training distribution's test set, which every dataset has.
ORIGINAL_SPLIT = "test"


class ConditionBase(Configurable):
    """An evaluation condition, registered with ``@register("condition", name)``.

    Attributes:
        label: the name in tables and figures (``None``: the registered name, capitalised).
        splits: splits of the run's dataset it reads (``test``, ``ood``, ...); the driver
            loads them with the others before anything runs. A class whose splits depend on
            the configuration overrides :meth:`needed_splits`.
        needs_bound: whether it needs a threat model (``adversary.bound``).
        reads_sections: component sections of the configuration it reads (e.g. ``real``: a
            dataset of its own); a configured one that nothing reads is an error.
        section, options_class: its configuration section and options
            (:class:`~robustgame.options.Configurable`); :attr:`options` holds them.
    """

    label: ClassVar[str | None] = None
    splits: ClassVar[tuple[str, ...]] = ()
    needs_bound: ClassVar[bool] = False
    reads_sections: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def needed_splits(cls, cfg: Any) -> tuple[str, ...]:
        """The dataset splits a run with ``cfg`` must load for this condition."""
        return tuple(cls.splits)

    def prepare(self, ctx: "RunView", cache: dict[str, Any]) -> Any:
        """What every scheme shares, computed once (a prepared TensorDict ``[N]``, usually).

        Args:
            ctx: the run.
            cache: shared by the conditions of one evaluation, to prepare a split once for
                several of them (:func:`prepared_split`).
        """
        raise NotImplementedError(f"{type(self).__name__} does not define prepare()")

    def prepare_schemes(self, ctx: "RunView", forecasters: dict[str, torch.nn.Module], shared: Any) -> None:
        """Called once after :meth:`prepare` and before any :meth:`inputs`, with every scheme's
        forecaster (frozen, in eval mode, by scheme in ``schemes.run`` order) and this
        condition's shared inputs: for what needs all of them (e.g. a transfer attack, each
        scheme attacked with the worst cases found against the others). Default: nothing."""
        return None

    def report(self) -> dict[str, Any] | None:
        """What the condition says about how it scored, beyond the costs, as plain data (called
        once after every scheme is scored; ``results.json``'s ``condition_reports[name]``).
        ``table.md`` prints two optional keys: ``note`` (a sentence) and ``wins``
        (``{scheme: {member: count}}``, e.g. which member of an attack ensemble found each
        sample's worst case). Default: ``None`` (nothing to say)."""
        return None

    def inputs(self, ctx: "RunView", scheme: str, forecaster: torch.nn.Module, shared: Any) -> Any:
        """This scheme's inputs (default: the shared ones). ``forecaster`` is the scheme's,
        frozen, in eval mode; an attack on it is computed here."""
        return shared

    def score(self, ctx: "RunView", forecaster: torch.nn.Module, inputs: Any) -> torch.Tensor:
        """The per-sample cost ``[N]`` (float64, CPU) of ``forecaster`` on ``inputs``: by default
        𝒥's reported terms J^C(û) − J^C(u) + λf‖s_F − ŝ_F‖² (:func:`~robustgame.scoring.per_sample_costs`),
        the forecast made from ``history_adv`` where ``inputs`` has it."""
        with torch.no_grad():  # scoring only: no autograd graph through the controller
            return per_sample_costs(forecaster, ctx.exp.controller, inputs, **ctx.exp.cost_kwargs())["cost"]

    def perturbed(self, inputs: Any) -> torch.Tensor | None:
        """The histories this scheme was scored on, where they differ from the clean ones
        (``history_adv`` ``[N, H, p]``), kept for :func:`robustgame.load_run`; else ``None``."""
        if isinstance(inputs, TensorDict) and keys.HISTORY_ADV in inputs.keys():
            return inputs.get(keys.HISTORY_ADV).detach().cpu()
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def prepared_split(ctx: "RunView", cache: dict[str, Any], split: str) -> TensorDict:
    """The run's split ``split``, with the truth's plan cost cached, prepared once per evaluation."""
    key = f"split:{split}"
    if key not in cache:
        exp = ctx.exp
        cache[key] = prepare_condition(exp.data.splits[split], exp.controller, None, exp.cfg.evaluation.batch_size)
    return cache[key]


def first_shifted(conditions: Any, cfg: Any = None) -> tuple[str, str] | None:
    """``(condition, split)``: the first registered condition of ``conditions`` (in their order)
    that reads a split of the run's dataset other than :data:`ORIGINAL_SPLIT` (the shifted test
    set the paper's headline is about, e.g. ``ood``); ``None`` where none does. The driver's
    defaults (which split a figure shows, which condition a sweep maps) are derived from it,
    so that it names no condition itself."""
    from robustgame.errors import UnknownComponentError
    from robustgame.registry import REGISTRY

    for name in conditions:
        try:
            cls = REGISTRY.spec("condition", name).factory
        except UnknownComponentError:  # an extra test set, or a results file from elsewhere
            continue
        if not (isinstance(cls, type) and issubclass(cls, ConditionBase)):
            continue
        for split in (cls.needed_splits(cfg) if cfg is not None else cls.splits):
            if split != ORIGINAL_SPLIT:
                return name, split
    return None
