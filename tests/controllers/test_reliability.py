"""Reliability (issue 16): no silent wrong answers, and an ``mpc_native`` that never aborts a game.

Each test would fail on the code before the fix: the fallback test raised SolverFailedError,
integer inputs gave an integer plan of zeros, and bounds without a feasible point were
dropped silently.
"""

from __future__ import annotations

import math
import warnings

import pytest
import torch

from robustgame.controllers.base import SolverFallbackWarning
from robustgame.controllers.native import NativeMPC
from robustgame.errors import InvalidInputError
from robustgame.registry import available, make

NAMES = available("controller")
OK = dict(A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], Q=[[1.0, 0.0], [0.0, 1.0]], R=[[1.0]], horizon=5)
INF = math.inf


@pytest.mark.parametrize("case_name", ["arima", "lane_change"])
def test_mpc_native_falls_back_per_row_instead_of_raising(lib, case_name: str) -> None:
    case = lib.arima_case() if case_name == "arima" else lib.lane_change_case()
    x0, ref = case.draw(12, 3)
    # one active-set iteration and no ADMM: every row whose active set is not found at once fails
    crippled = NativeMPC(**case.kwargs, admm_iters=0, max_active_set_iters=1, fallback_admm_iters=0)
    x0g, refg = x0.clone().requires_grad_(True), ref.clone().requires_grad_(True)
    with pytest.warns(SolverFallbackWarning, match=r"mpc_native: (\d+) of 12 row\(s\) missed kkt_tol") as rec:
        _, u = crippled.solve(x0g, refg)
    n_fb = crippled.stats_dict()["fallback_rows"]
    assert n_fb > 0 and f"{n_fb} of 12" in str(rec[0].message)
    torch.testing.assert_close(u.detach().numpy(), lib.cvxpy_oracle(case.kwargs, x0, ref), atol=1e-6, rtol=0)
    # the fallen-back rows' gradient (and its derivative) is that of the exact solution
    w = torch.linspace(-1, 1, u.numel(), dtype=torch.float64).reshape(u.shape)
    g_fb = torch.autograd.grad((u * w).sum() + (u**2).sum(), refg, create_graph=True)[0]
    x0e, refe = x0.clone().requires_grad_(True), ref.clone().requires_grad_(True)
    _, ue = NativeMPC(**case.kwargs).solve(x0e, refe)
    g_ex = torch.autograd.grad((ue * w).sum() + (ue**2).sum(), refe, create_graph=True)[0]
    torch.testing.assert_close(g_fb, g_ex, atol=1e-8, rtol=0)
    v = torch.ones_like(ref)
    (hv_fb,) = torch.autograd.grad((g_fb * v).sum(), refg)
    (hv_ex,) = torch.autograd.grad((g_ex * v).sum(), refe)
    torch.testing.assert_close(hv_fb, hv_ex, atol=1e-8, rtol=0)


def test_mpc_native_impossible_tolerance_falls_back(lib) -> None:
    case = lib.lane_change_case()
    x0, ref = case.draw(6, 5)
    ctrl = NativeMPC(**case.kwargs, kkt_tol=1e-300, fallback_admm_iters=10)
    with pytest.warns(SolverFallbackWarning):
        _, u = ctrl.solve(x0, ref)
    assert ctrl.stats_dict()["fallback_rows"] > 0
    torch.testing.assert_close(u.numpy(), lib.cvxpy_oracle(case.kwargs, x0, ref), atol=1e-6, rtol=0)


@pytest.mark.parametrize("name", NAMES)
def test_integer_inputs_are_promoted_not_truncated(name: str) -> None:
    kw = {**OK, "u_min": -2.0, "u_max": 2.0} if name != "lq_tracking" else OK
    ctrl = make("controller", name, **kw)
    x0 = torch.tensor([[1, 0], [0, -1]])
    ref = torch.zeros(2, 5, 2, dtype=torch.int64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolverFallbackWarning)
        x, u = ctrl.solve(x0, ref)
        x_f, u_f = ctrl.solve(x0.double(), ref.double())
    assert u.dtype == torch.float64 and x.dtype == torch.float64
    assert float(u.abs().max()) > 0.1  # steering back to 0 takes real controls
    torch.testing.assert_close(u, u_f, atol=1e-9, rtol=0)


@pytest.mark.parametrize("name", [n for n in NAMES if n != "lq_tracking"])
@pytest.mark.parametrize(
    "bounds, message",
    [
        (dict(u_min=INF, u_max=INF), r"u_min is \+inf for channel\(s\) \[0\].*no feasible point"),
        (dict(x_min=[INF, 0.0]), r"x_min is \+inf for channel\(s\) \[0\]"),
        (dict(u_max=-INF), r"u_max is -inf for channel\(s\) \[0\]"),
        (dict(x_max=[1.0, -INF]), r"x_max is -inf for channel\(s\) \[1\]"),
    ],
)
def test_bounds_without_a_feasible_point_are_refused(name: str, bounds: dict, message: str) -> None:
    with pytest.raises(InvalidInputError, match=message):
        make("controller", name, **OK, **bounds)


@pytest.mark.parametrize("horizon", [15, 20, 25])
def test_unstable_but_feasible_problem_agrees_with_cvxpy(lib, horizon: int) -> None:
    """A = 2: the open-loop condensed Hessian has condition number ~4^F (1e15 at F = 25), where
    mpc_native reported infeasible rows and mpc_qp / mpc_cvxpylayers were ~1 % off; the
    pre-stabilised condensing keeps every controller exact."""
    kw = dict(A=[[2.0]], B=[[1.0]], Q=[[1.0]], R=[[1.0]], horizon=horizon, u_min=-1.0, u_max=1.0, x_min=0.0, x_max=0.1)
    g = torch.Generator().manual_seed(horizon)
    x0 = 0.1 * torch.rand(5, 1, generator=g, dtype=torch.float64)
    ref = 0.2 * torch.rand(5, horizon, 1, generator=g, dtype=torch.float64) - 0.05
    u_ref = torch.as_tensor(lib.cvxpy_oracle(kw, x0, ref))
    for name in ("mpc_native", "mpc_qp", "mpc_cvxpylayers"):
        ctrl = make("controller", name, **kw)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no fallback and no ill-conditioning warning
            x, u = ctrl.solve(x0, ref)
        torch.testing.assert_close(u, u_ref, atol=1e-7, rtol=0, msg=name)
        assert float(x[:, 1:].min()) >= -1e-9 and float(x[:, 1:].max()) <= 0.1 + 1e-9, name
    native = make("controller", "mpc_native", **kw)
    from robustgame.controllers import check_gradients

    assert check_gradients(native, x0, ref).passed
