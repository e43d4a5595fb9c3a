"""Controllers take one MPC problem: an MPCProblem, a mapping of its fields, or the fields by keyword."""

from __future__ import annotations

import inspect

import pytest
import torch

from robustgame.controllers.problem import FIELDS, MPCProblem
from robustgame.errors import ConfigError, InvalidInputError
from robustgame.registry import available, make

NAMES = available("controller")
OK = dict(A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], Q=[[1.0, 0.0], [0.0, 1.0]], R=[[1.0]], horizon=5)


def _kw(name: str) -> dict:
    return OK if name == "lq_tracking" else {**OK, "u_min": -1.0, "u_max": 1.0}


@pytest.mark.parametrize("name", NAMES)
def test_problem_mapping_and_fields_give_the_same_plan(name: str) -> None:
    kw = _kw(name)
    x0 = torch.tensor([[1.0, 0.5], [-0.5, 0.0]], dtype=torch.float64)
    ref = torch.zeros(2, 5, 2, dtype=torch.float64)
    _, u_fields = make("controller", name, **kw).solve(x0, ref)
    problem = MPCProblem.create(**kw)
    ctrl = make("controller", name, problem=problem)
    assert ctrl.problem is problem
    _, u_problem = ctrl.solve(x0, ref)
    _, u_map = make("controller", name, problem=dict(kw)).solve(x0, ref)
    torch.testing.assert_close(u_problem, u_fields, atol=1e-9, rtol=0)
    torch.testing.assert_close(u_map, u_fields, atol=1e-9, rtol=0)


@pytest.mark.parametrize("name", NAMES)
def test_one_signature_lists_the_fields_and_rejects_misspellings(name: str) -> None:
    cls = type(make("controller", name, **_kw(name)))
    params = list(inspect.signature(cls).parameters)
    assert params[0] == "problem" and params[1 : 1 + len(FIELDS)] == list(FIELDS)
    with pytest.raises(ConfigError, match=r"'u_mni' \(did you mean 'u_min'\?\)"):
        make("controller", name, **OK, u_mni=1.0)
    with pytest.raises(InvalidInputError, match="either an MPCProblem or its fields"):
        cls(MPCProblem.create(**OK), horizon=5)
    with pytest.raises(InvalidInputError, match="needs horizon"):
        cls(A=OK["A"], B=OK["B"], Q=OK["Q"], R=OK["R"])


@pytest.mark.parametrize("name", NAMES)
def test_keyword_call_and_empty_batch(name: str) -> None:
    ctrl = make("controller", name, **_kw(name))
    x0 = torch.tensor([[1.0, 0.5]], dtype=torch.float64)
    ref = torch.zeros(1, 5, 2, dtype=torch.float64)
    x, u = ctrl(x0=x0, forecast=ref)  # tensordict's dispatch: tensors in, (x, u) out
    x_s, u_s = ctrl.solve(x0, ref)
    torch.testing.assert_close(u, u_s)
    torch.testing.assert_close(x, x_s)
    x, u = ctrl.solve(torch.zeros(0, 2, dtype=torch.float64), torch.zeros(0, 5, 2, dtype=torch.float64))
    assert x.shape == (0, 6, 2) and u.shape == (0, 5, 1)
