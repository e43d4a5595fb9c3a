"""Training schemes: how each compared forecaster is trained, registered by name (kind ``"scheme"``).

Built in (design §4, §6): the baselines ``original``, ``data_added`` and ``random`` (MSE
fine-tuning on their own training sets), the robust schemes ``robust`` (the paper's game),
``robust_pgd`` and ``robust_pgd_added`` (the per-sample inner maximisation on the observed
history), ``robust_process`` (on the innovations, design §7.4) and ``robust_union`` (on both), and
the ``oracle`` reference (trained on the shifted distribution). A new one subclasses
:class:`SchemeBase` (or :class:`~robustgame.schemes.finetuned.FinetunedScheme` for a baseline
on its own data) and registers with ``@register("scheme", name)``; ``schemes.run`` then names it,
its options sit in its own top-level section, and the driver trains, evaluates, compares (by
its ``role``), diagnoses and resumes it like the built-in ones.
"""

from robustgame.schemes.base import ROLES, SchemeBase

#: The schemes a configuration without ``schemes.run`` trains (the paper's four).
DEFAULT_SCHEMES: tuple[str, ...] = ("original", "data_added", "random", "robust")

__all__ = ["ROLES", "SchemeBase", "DEFAULT_SCHEMES"]
