"""The clean conditions: test sets scored as they are (design §4).

``original`` (the test split of the training distribution), ``ood`` (the shifted one),
``real`` (windows of real series: the dataset's ``real`` split, or the ``real`` section's
dataset), and :class:`ExtraSet`, one per ``evaluation.extra`` entry.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from robustgame.conditions.base import ConditionBase, prepared_split
from robustgame.errors import ConfigError
from robustgame.registry import register
from robustgame.scoring import prepare_condition

if TYPE_CHECKING:
    from robustgame.context import RunView
    from robustgame.data_ref import DataRef

__all__ = ["Original", "OoD", "Real", "ExtraSet"]


@register("condition", "original")
class Original(ConditionBase):
    """The original test set: the training distribution."""

    label = "Original"
    splits = ("test",)

    def prepare(self, ctx: "RunView", cache: dict[str, Any]) -> Any:
        return prepared_split(ctx, cache, "test")


@register("condition", "ood")
class OoD(ConditionBase):
    """The out-of-distribution test set (the dataset's ``ood`` split)."""

    label = "OoD"
    splits = ("ood",)

    def prepare(self, ctx: "RunView", cache: dict[str, Any]) -> Any:
        return prepared_split(ctx, cache, "ood")


@register("condition", "real")
class Real(ConditionBase):
    """Windows of real series: the ``real`` section's dataset (its ``test`` split, else its
    first) where one is configured, else the run's dataset's ``real`` split."""

    label = "Real series"
    reads_sections = ("real",)

    @classmethod
    def needed_splits(cls, cfg: Any) -> tuple[str, ...]:
        return () if cfg.real is not None else ("real",)

    def prepare(self, ctx: "RunView", cache: dict[str, Any]) -> Any:
        exp = ctx.exp
        if exp.data.real is not None:
            return prepare_condition(exp.data.real, exp.controller, None, exp.cfg.evaluation.batch_size)
        return prepared_split(ctx, cache, "real")


class ExtraSet(ConditionBase):
    """A named extra test set (``evaluation.extra.<name>``, a :class:`~robustgame.data_ref.DataRef`),
    scored clean; made by the driver for each entry, not registered."""

    def __init__(self, name: str = "", ref: "DataRef | None" = None) -> None:
        super().__init__()
        if ref is None:
            raise ConfigError("an extra test set needs a DataRef (evaluation.extra.<name>: {split: ..., dataset: {...}})")
        self.name, self.ref = name, ref

    def prepare(self, ctx: "RunView", cache: dict[str, Any]) -> Any:
        exp = ctx.exp
        return prepare_condition(exp.data_ref(self.ref, f"evaluation.extra.{self.name}"), exp.controller, None,
                                 exp.cfg.evaluation.batch_size)
