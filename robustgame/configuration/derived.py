"""The component arguments the runner derives, declared once.

The builders of :mod:`robustgame.runner.build` inject exactly these (from the dataset's info
and normaliser, the built models or the top-level ``dtype``) through :func:`inject`, and
:mod:`robustgame.configuration.loader` refuses a configuration file that sets one. Keys that are
listed but never injected (``in_keys``, ``out_keys``) are fixed by the runner's key vocabulary.
"""

from __future__ import annotations

from typing import Any, Mapping

__all__ = ["DERIVED_ARGS", "RUNNER_FILLED", "inject"]

#: Section -> the arguments the runner derives for that section's component.
DERIVED_ARGS: dict[str, frozenset[str]] = {
    "dataset": frozenset({"dtype"}),
    "real": frozenset({"dtype", "history_len", "horizon"}),
    "forecaster": frozenset({"history_len", "in_channels", "horizon", "out_channels", "history_mean",
                             "history_std", "future_mean", "future_std", "dataset_info", "in_keys", "out_keys"}),
    "adversary": frozenset({"history_len", "in_channels", "history_mean", "history_std", "in_keys", "out_keys"}),
    "controller": frozenset({"horizon", "in_keys", "out_keys"}),
    "solver": frozenset({"min_params", "max_params"}),
}

#: Section -> the arguments the runner fills in only where the configuration leaves them out (the
#: run's seed; the dataset's adversary channels): the loader does not fill in their defaults.
RUNNER_FILLED: dict[str, frozenset[str]] = {"dataset": frozenset({"seed"}), "real": frozenset({"seed"}),
                                            "adversary": frozenset({"channel_mask"})}


def inject(section: str, derived: Mapping[str, Any], args: Mapping[str, Any]) -> dict[str, Any]:
    """``args`` from the configuration plus the ``derived`` ones (which must be declared in
    :data:`DERIVED_ARGS`: a builder that injects anything else is a bug caught here)."""
    undeclared = sorted(set(derived) - DERIVED_ARGS[section])
    if undeclared:
        raise AssertionError(f"the runner injects {undeclared} into {section!r} without declaring them in DERIVED_ARGS")
    return {**args, **derived}
