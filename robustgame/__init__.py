"""robustgame: forecasters trained against an adversary, with a differentiable MPC in the loss.

The public surface is small on purpose:

* :func:`register`, :func:`make`, :func:`available` — components by name (see :mod:`robustgame.registry`);
* :mod:`robustgame.keys` — the TensorDict key vocabulary and tensor layout;
* :class:`GameCost` and :func:`control_cost` — the game cost 𝒥 and J^C;
* :func:`check_equilibrium` — first- and second-order checks of a solution of the game;
* :func:`load_run` and :func:`load_forecaster` — a finished run's models, ready to use;
* :func:`load_config` — an experiment configuration (a YAML file, or a shipped name such as ``"arima_quick"``).
"""

from __future__ import annotations

from robustgame import keys
from robustgame.registry import available, make, register

__version__ = "0.1.0"

__all__ = ["register", "make", "available", "keys", "GameCost", "control_cost", "check_equilibrium", "load_run",
           "load_forecaster", "load_config", "__version__"]


def __getattr__(name: str):
    # torch and the solver machinery load only when asked for, so `robustgame --help` (which
    # imports this package) stays fast
    if name in ("GameCost", "control_cost"):
        from robustgame import costs

        return getattr(costs, name)
    if name == "check_equilibrium":
        from robustgame.solvers.equilibrium import check_equilibrium

        return check_equilibrium
    if name in ("load_run", "load_forecaster"):  # the runner pulls in the data and plotting stack
        from robustgame.analysis import load

        return getattr(load, name)
    if name == "load_config":
        from robustgame.configuration.loader import load_config

        return load_config
    raise AttributeError(f"module 'robustgame' has no attribute {name!r}")
