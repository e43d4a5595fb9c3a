"""Bad input: each gets an error that names the argument and, for batch data, the rows."""

from __future__ import annotations

import math
import warnings

import pytest
import torch

from robustgame.controllers.cvxpy_layer import SolverFallbackWarning
from robustgame.errors import ConfigError, InfeasibleProblemError, InvalidInputError, ShapeError
from robustgame.registry import available, make

NAMES = available("controller")
OK = dict(A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], Q=[[1.0, 0.0], [0.0, 1.0]], R=[[1.0]], horizon=5)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize(
    "change, error, message",
    [
        (dict(A=[[1.0, 0.1, 0.0], [0.0, 1.0, 0.0]]), ShapeError, r"A must be square"),
        (dict(B=[[0.0], [0.1], [1.0]]), ShapeError, r"B must be \[n, m\] = \[2, m\]"),
        (dict(Q=[[1.0]]), ShapeError, r"Q must be \[q, q\] = \[2, 2\]"),
        (dict(R=[[1.0, 0.0], [0.0, 1.0]]), ShapeError, r"R must be \[m, m\] = \[1, 1\]"),
        (dict(Qf=[[1.0]]), ShapeError, r"Qf must be \[q, q\]"),
        (dict(Q=[[1.0, 0.5], [0.0, 1.0]]), InvalidInputError, r"Q must be symmetric"),
        (dict(Q=[[1.0, 0.0], [0.0, -0.5]]), InvalidInputError, r"Q must be positive semidefinite; its smallest eigenvalue is -0.5"),
        (dict(R=[[0.0]]), InvalidInputError, r"R must be positive definite"),
        (dict(u_min=1.0, u_max=0.5), InvalidInputError, r"u_min > u_max for channel\(s\) \[0\]"),
        (dict(x_min=[0.0, 2.0], x_max=[1.0, 1.0]), InvalidInputError, r"x_min > x_max for channel\(s\) \[1\]"),
        (dict(x_min=[0.0, 0.0, 0.0]), ShapeError, r"x_min must be a scalar or have 2 entries"),
        (dict(u_max=math.nan), InvalidInputError, r"u_max contains NaN"),
        (dict(horizon=0), InvalidInputError, r"horizon must be a positive integer"),
    ],
)
def test_bad_problem_data(name: str, change: dict, error: type, message: str) -> None:
    with pytest.raises(error, match=message):
        make("controller", name, **{**OK, **change})


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize(
    "x0_shape, ref_shape, message",
    [
        ((3, 3), (3, 5, 2), r"x0 must be \[N, n\] = \[N, 2\], got \[3, 3\]"),
        ((3, 2), (3, 4, 2), r"reference must be \[N, F, q\] = \[N, 5, 2\] \(horizon=5"),
        ((3, 2), (3, 5, 1), r"reference must be \[N, F, q\] = \[N, 5, 2\]"),
        ((3, 2), (2, 5, 2), r"x0 has 3 rows but reference has 2"),
    ],
)
def test_bad_shapes_at_solve(name: str, x0_shape: tuple, ref_shape: tuple, message: str) -> None:
    ctrl = make("controller", name, **OK)
    with pytest.raises(ShapeError, match=message):
        ctrl.solve(torch.zeros(x0_shape), torch.zeros(ref_shape))


@pytest.mark.parametrize("name", NAMES)
def test_nan_and_inf_name_the_rows(name: str) -> None:
    ctrl = make("controller", name, **OK)
    x0, ref = torch.zeros(5, 2), torch.zeros(5, 5, 2)
    bad = x0.clone()
    bad[1, 0] = math.nan
    bad[3, 1] = math.inf
    with pytest.raises(InvalidInputError, match=r"x0 contains NaN or inf in batch row\(s\) 1, 3"):
        ctrl.solve(bad, ref)
    bad = ref.clone()
    bad[2, 4, 1] = -math.inf
    with pytest.raises(InvalidInputError, match=r"reference contains NaN or inf in batch row\(s\) 2;"):
        ctrl.solve(x0, bad)


BOXED = {**OK, "u_min": -1.0, "u_max": 1.0, "x_min": [-10.0, -2.0], "x_max": [10.0, 2.0]}


@pytest.mark.parametrize("name", [n for n in NAMES if n != "lq_tracking"])
def test_x0_outside_the_state_box(name: str) -> None:
    ctrl = make("controller", name, **BOXED)
    x0 = torch.zeros(4, 2, dtype=torch.float64)
    x0[0, 1] = 2.5
    x0[2, 1] = -3.0
    with pytest.raises(InvalidInputError, match=r"x0 lies outside the state box .* batch row\(s\) 0, 2 \(channel\(s\) \[1\]\)"):
        ctrl.solve(x0, torch.zeros(4, 5, 2, dtype=torch.float64))
    x0[0, 1] = 2.0  # on the boundary is inside
    x0[2, 1] = -2.0
    ctrl.solve(x0, torch.zeros(4, 5, 2, dtype=torch.float64))
    # the box is cached per dtype: a float32 x0 and an in-place edit of the bounds are checked anew
    with pytest.raises(InvalidInputError, match=r"batch row\(s\) 3 "):
        ctrl.solve(torch.tensor([[0.0, 0.0]] * 3 + [[0.0, 2.1]]), torch.zeros(4, 5, 2))
    ctrl.problem.x_max[1] = 1.5
    with pytest.raises(InvalidInputError, match=r"batch row\(s\) 0 "):
        ctrl.solve(x0, torch.zeros(4, 5, 2, dtype=torch.float64))


@pytest.mark.parametrize("name", ["mpc_qp", "mpc_cvxpylayers"])
def test_soft_state_bounds_accept_x0_outside_the_box(name: str) -> None:
    ctrl = make("controller", name, **BOXED, soft_state_bounds=True)
    x0 = torch.tensor([[0.0, 2.5]], dtype=torch.float64)
    x, _ = ctrl.solve(x0, torch.zeros(1, 5, 2, dtype=torch.float64))
    assert float(x[0, -1, 1]) < 2.0  # steered back into the box


# x_{t+1} = x_t − u_t + r_{t+1}, |u| ≤ 0.1, |x| ≤ 1: a push of 0.3 per step cannot be held
INFEASIBLE = dict(A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=10, u_min=-0.1, u_max=0.1,
                  x_min=-1.0, x_max=1.0, E=[[1.0]])


@pytest.mark.parametrize("name, options", [("mpc_qp", {}), ("mpc_cvxpylayers", {}), ("mpc_cvxpylayers", {"fallback": False})])
def test_infeasible_rows_are_named(name: str, options: dict) -> None:
    ctrl = make("controller", name, **INFEASIBLE, **options)
    x0 = torch.zeros(4, 1, dtype=torch.float64)
    ref = torch.zeros(4, 10, 1, dtype=torch.float64)
    ref[1] = 0.3
    ref[3] = -0.3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolverFallbackWarning)  # the fallback then finds them infeasible
        with pytest.raises(InfeasibleProblemError, match=r"batch row\(s\) 1, 3; .*soft_state_bounds=True"):
            ctrl.solve(x0, ref)


def test_lq_tracking_rejects_bounds() -> None:
    with pytest.raises(ConfigError, match=r"finite bounds were given for u_max, x_min.*'mpc_qp'"):
        make("controller", "lq_tracking", **OK, u_max=1.0, x_min=[-1.0, -math.inf])
    make("controller", "lq_tracking", **OK, u_max=math.inf)  # an infinite bound is no bound


def test_mpc_qp_rejects_unknown_solver_and_bad_penalty() -> None:
    with pytest.raises(ConfigError, match=r"qpsolvers solver 'quadprog_typo' is not installed; installed: .*piqp"):
        make("controller", "mpc_qp", **OK, solver="quadprog_typo")
    with pytest.raises(ConfigError, match=r"state_penalty must be a positive finite number"):
        make("controller", "mpc_qp", **OK, soft_state_bounds=True, state_penalty=-1.0)
