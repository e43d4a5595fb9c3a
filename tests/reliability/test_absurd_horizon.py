"""An absurd horizon is a size error before anything is allocated (issue 32).

A controller made with ``horizon=1000000`` used to end in an allocator error for terabytes:
the condensed MPC matrices are dense and grow as F².
"""

from __future__ import annotations

import pytest

import robustgame as rg
from robustgame.controllers import problem
from robustgame.errors import InvalidInputError

F = 4
PROBLEM = dict(A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]])


def _ctrl(name="lq_tracking", horizon=F):
    return rg.make("controller", name, horizon=horizon, **PROBLEM)


@pytest.mark.parametrize("name", ["lq_tracking", "mpc_native", "mpc_qp"])
def test_an_absurd_horizon_is_a_size_error_naming_the_horizon_and_the_bytes(name):
    with pytest.raises(InvalidInputError) as e:
        _ctrl(name, horizon=1_000_000)
    msg = str(e.value)
    need = problem.condensed_bytes(1, 1, 1, 1_000_000)  # 7.2e13 bytes: more than any machine this runs on
    assert "horizon F = 1000000 is too long" in msg and f"({need} bytes)" in msg and "shorten the horizon" in msg


def test_the_size_check_compares_the_estimate_with_the_limit():
    need = problem.condensed_bytes(2, 1, 1, 10)
    assert need == 8 * 100 * (2 + 4 + 1 + 2 + 2 + 4)
    problem.check_horizon_memory(2, 1, 1, 10, limit=need)  # exactly fits
    with pytest.raises(InvalidInputError, match=r"horizon F = 10 is too long.*here F <= 9 fits"):
        problem.check_horizon_memory(2, 1, 1, 10, limit=need - 1)
    # an ordinary horizon builds as before
    assert problem.MPCProblem.create(horizon=50, **PROBLEM).horizon == 50
