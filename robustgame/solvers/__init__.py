"""Game solvers: seek a local equilibrium of min over one parameter set, max over another.

Registered solvers (``make("solver", NAME, min_params=..., max_params=..., lr_min=..., lr_max=...)``):
``alternating_adam`` (the paper's), ``simultaneous_gda`` and ``follow_the_ridge``; see
:mod:`robustgame.solvers.base` for the protocol and :mod:`robustgame.solvers.equilibrium` for
:func:`check_equilibrium` (and :func:`check_per_sample_minimax` for a per-sample max
player). Every public module here is imported when the registry is first queried.
"""

from robustgame.solvers.base import GameSolverBase
from robustgame.solvers.equilibrium import EquilibriumReport, check_equilibrium
from robustgame.solvers.per_sample_equilibrium import PerSampleMinimaxReport, check_per_sample_minimax

__all__ = ["GameSolverBase", "EquilibriumReport", "check_equilibrium", "PerSampleMinimaxReport",
           "check_per_sample_minimax"]
