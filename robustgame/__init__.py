"""robustgame: forecasters trained against an adversary, with a differentiable MPC in the loss.

The public surface is small on purpose:

* :func:`register`, :func:`make`, :func:`available` — components by name (see :mod:`robustgame.registry`);
* :mod:`robustgame.keys` — the TensorDict key vocabulary and tensor layout;
* :class:`GameCost` and :func:`control_cost` — the game cost 𝒥 and J^C;
* :func:`check_equilibrium` — first- and second-order checks of a solution of the game.
"""

from __future__ import annotations

from robustgame import keys
from robustgame.costs import GameCost, control_cost
from robustgame.registry import available, make, register

__version__ = "0.1.0"

__all__ = ["register", "make", "available", "keys", "GameCost", "control_cost", "check_equilibrium", "__version__"]


def __getattr__(name: str):
    # the equilibrium check pulls in the solver machinery; import it only when asked for
    if name == "check_equilibrium":
        from robustgame.solvers.equilibrium import check_equilibrium

        return check_equilibrium
    raise AttributeError(f"module 'robustgame' has no attribute {name!r}")
