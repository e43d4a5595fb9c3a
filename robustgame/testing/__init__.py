"""Public contract checks, one per kind of component, for plugin authors and the test suite.

Each ``check_<kind>(name_or_class, **construction_args)`` builds the component (by registered
name, or by calling a class) and checks what every component of its kind must do: shapes,
keys, dtype and device, gradient flow, determinism, and clear errors on bad input. A failure
is an ``AssertionError`` that names the component and what failed, so the checks drop into
any test runner::

    from robustgame.testing import check_forecaster

    def test_my_forecaster():
        check_forecaster("my_forecaster", hidden=8)
"""

from robustgame.testing.controllers import check_controller
from robustgame.testing.datasets import check_dataset
from robustgame.testing.models import check_adversary, check_forecaster, check_prior
from robustgame.testing.runs import check_condition, check_scheme
from robustgame.testing.solvers import check_solver

__all__ = ["check_forecaster", "check_adversary", "check_controller", "check_solver", "check_dataset",
           "check_prior", "check_scheme", "check_condition"]
