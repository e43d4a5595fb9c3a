"""Controllers: differentiable MPCs ``(x0, reference) -> (x, u)``, registered by name.

The problem they all solve is documented in :mod:`robustgame.controllers.problem`. Every
public module here is imported when the registry is first queried.
"""

from robustgame.controllers.base import ControllerBase
from robustgame.controllers.gradcheck import GradientCheck, check_gradients
from robustgame.controllers.problem import MPCProblem

__all__ = ["ControllerBase", "GradientCheck", "MPCProblem", "check_gradients"]
