"""Evaluation conditions: how every trained forecaster is tested, registered by name (kind
``"condition"``).

Built in (design §4, §6, §7): ``original``, ``ood`` and ``real`` (clean test sets, with each
``evaluation.extra`` set), ``adversarial`` (the paper game's final adversary on the original
test set), ``attack`` (a fresh strong attack on each frozen forecaster) and ``closed_loop``,
``closed_loop_ood`` (receding-horizon episodes). A new one subclasses :class:`ConditionBase`
and registers with ``@register("condition", name)``; ``evaluation.conditions`` then names it
and its options sit in its own top-level section (``robustgame list condition``).
"""

from robustgame.conditions.base import ConditionBase

#: The conditions a configuration without ``evaluation.conditions`` is scored on (the paper's).
DEFAULT_CONDITIONS: tuple[str, ...] = ("original", "ood", "adversarial")

__all__ = ["ConditionBase", "DEFAULT_CONDITIONS"]
