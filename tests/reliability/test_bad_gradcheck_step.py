"""check_gradients refuses a finite-difference step or tolerance it cannot use (issue 32).

``check_gradients(eps=0)`` used to report "FAILED ... nan": every finite difference divided by zero.
"""

from __future__ import annotations

import pytest
import torch

import robustgame as rg
from robustgame.controllers import check_gradients
from robustgame.errors import InvalidInputError

F = 4
PROBLEM = dict(A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]])


def _ctrl(name="lq_tracking", horizon=F):
    return rg.make("controller", name, horizon=horizon, **PROBLEM)


@pytest.mark.parametrize("kw, name", [({"eps": 0}, "eps"), ({"eps": 0.0}, "eps"), ({"eps": -1e-6}, "eps"),
                                      ({"eps": float("nan")}, "eps"), ({"eps": float("inf")}, "eps"),
                                      ({"tol": -1.0}, "tol"), ({"atol": float("nan")}, "atol")])
def test_check_gradients_refuses_a_step_or_tolerance_it_cannot_use(kw, name):
    x0, ref = torch.ones(2, 1), torch.randn(2, F, 1)
    with pytest.raises(InvalidInputError) as e:
        check_gradients(_ctrl(), x0, ref, **kw)
    msg = str(e.value)
    assert f"{name} must be a finite number" in msg and f"{name}=1e-" in msg  # what is wrong, and a value to use
    assert check_gradients(_ctrl(), x0, ref).passed  # the defaults still check
