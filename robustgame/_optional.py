"""Imports of optional dependencies, with the extra to install named in the error.

The core (ARIMA data, the MLP/LSTM/transformer forecasters, ``mpc_native``/``mpc_qp``/``lq``
controllers, every solver and the runner) needs only the required dependencies. These parts
need an extra (``pip install "robustgame[EXTRA]"``):

==================  ===================  ====================================
extra               modules              needed by
==================  ===================  ====================================
``lanechange``      ``highway_env``      dataset ``lane_change``
``highd``           ``pandas``           dataset ``highd``
``cvxpylayers``     ``cvxpy``,           controller ``mpc_cvxpylayers``
                    ``cvxpylayers``,
                    ``diffcp``
``sweep``           ``ray``              ``robustgame sweep``
==================  ===================  ====================================
"""

from __future__ import annotations

import importlib
from types import ModuleType

from robustgame.errors import RobustGameError

__all__ = ["MissingDependencyError", "EXTRAS", "require"]

#: top-level module -> the extra that installs it
EXTRAS: dict[str, str] = {
    "highway_env": "lanechange",
    "pandas": "highd",
    "cvxpy": "cvxpylayers",
    "cvxpylayers": "cvxpylayers",
    "diffcp": "cvxpylayers",
    "clarabel": "cvxpylayers",
    "ray": "sweep",
}


class MissingDependencyError(RobustGameError, ImportError):
    """An optional dependency is not installed; the message names the extra that installs it."""


def require(module: str, what: str) -> ModuleType:
    """``importlib.import_module(module)``, or a :class:`MissingDependencyError` that says
    ``pip install "robustgame[EXTRA]"`` for ``what`` (e.g. ``"the lane_change dataset"``)."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        top = module.split(".")[0]
        missing = (exc.name or top).split(".")[0]
        if missing != top:  # the module exists but one of *its* imports failed: not ours to rename
            raise
        extra = EXTRAS.get(top)
        fix = f'pip install "robustgame[{extra}]"' if extra else f"pip install {top}"
        raise MissingDependencyError(f"{what} needs the optional package {top!r}, which is not installed; "
                                     f"install it with: {fix}") from exc
