"""Solutions: mpc_cvxpylayers, mpc_qp and an independent cvxpy solve agree; lq_tracking where no bound binds."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import qpsolvers
import torch

from robustgame.controllers.cvxpy_layer import SolverFallbackWarning
from robustgame.errors import SolverFailedError
from robustgame.registry import make

CASES = ["arima", "arima_exogenous", "lane_change"]


def _case(lib, name):
    return {"arima": lib.arima_case(), "arima_exogenous": lib.arima_case(E=0.1), "lane_change": lib.lane_change_case()}[name]


@pytest.mark.parametrize("case_name", CASES)
def test_constrained_controllers_agree_with_cvxpy(lib, case_name: str) -> None:
    case = _case(lib, case_name)
    x0, ref = case.draw(12, seed=1)
    u_oracle = lib.cvxpy_oracle(case.kwargs, x0, ref)
    share = lib.binding_share(case.kwargs, x0, ref, u_oracle)
    print(f"{case_name}: bounds bind in {share:.0%} of rows")
    assert share >= 0.5, f"instances too easy: bounds bind in only {share:.0%} of rows"
    for name in ("mpc_qp", "mpc_cvxpylayers"):
        ctrl = make("controller", name, **case.kwargs)
        with warnings.catch_warnings():
            warnings.simplefilter("error", SolverFallbackWarning)  # the reference must not need its fallback
            x, u = ctrl.solve(x0, ref)
        err = np.abs(u.numpy() - u_oracle).max()
        assert err < 1e-5, f"{name} differs from cvxpy by {err:.3g} on {case_name}"
        # the plan's states are the dynamics applied to its controls
        roll = ctrl.problem.rollout(x0, u, ref)
        torch.testing.assert_close(x, roll, atol=1e-9, rtol=0)


@pytest.mark.parametrize("case_name", ["arima", "lane_change"])
def test_lq_tracking_agrees_when_no_bound_binds(lib, case_name: str) -> None:
    case = _case(lib, case_name)
    N = 8
    g = torch.Generator().manual_seed(3)
    if case_name == "arima":
        x0 = torch.ones(N, 1, dtype=torch.float64)
        ref = 1.0 + torch.cumsum(0.02 * torch.randn(N, 25, 1, generator=g, dtype=torch.float64), 1)
    else:
        x0, _ = case.draw(N, seed=3)
        x0[:, 2] = 25.0
        t = 0.1 * torch.arange(1, 21, dtype=torch.float64)
        ref = torch.stack([25.0 * t.expand(N, 20), x0[:, 1:2].expand(N, 20), 25.0 + 0 * t.expand(N, 20), 0 * t.expand(N, 20)], -1)
        ref = ref + 0.05 * torch.randn(N, 20, 4, generator=g, dtype=torch.float64)
    u_oracle = lib.cvxpy_oracle(case.kwargs, x0, ref)
    assert lib.binding_share(case.kwargs, x0, ref, u_oracle, tol=1e-3) == 0.0
    _, u_lq = make("controller", "lq_tracking", **case.unbounded()).solve(x0, ref)
    assert np.abs(u_lq.numpy() - u_oracle).max() < 1e-6
    for name in ("mpc_qp", "mpc_cvxpylayers"):
        _, u = make("controller", name, **case.kwargs).solve(x0, ref)
        torch.testing.assert_close(u, u_lq, atol=1e-6, rtol=0)


@pytest.mark.parametrize("solver", [s for s in qpsolvers.available_solvers if s != "scs"])
def test_mpc_qp_takes_any_installed_solver(lib, solver: str) -> None:
    case = lib.lane_change_case()
    x0, ref = case.draw(6, seed=4)
    _, u_piqp = make("controller", "mpc_qp", **case.kwargs).solve(x0, ref)
    ctrl = make("controller", "mpc_qp", **case.kwargs, solver=solver)
    _, u = ctrl.solve(x0, ref)
    torch.testing.assert_close(u, u_piqp, atol=1e-7, rtol=0)
    assert bool(ctrl.last_info["polished"].all())


def test_soft_state_bounds_are_exact_when_feasible_and_agree_across_controllers(lib) -> None:
    case = lib.lane_change_case()
    x0, ref = case.draw(8, seed=5)
    _, u_hard = make("controller", "mpc_qp", **case.kwargs).solve(x0, ref)
    soft = make("controller", "mpc_qp", **case.kwargs, soft_state_bounds=True)
    _, u_soft = soft.solve(x0, ref)
    torch.testing.assert_close(u_soft, u_hard, atol=1e-8, rtol=0)
    assert float(soft.last_info["slack"].max()) < 1e-9


def test_soft_state_bounds_solve_infeasible_rows_like_cvxpy(lib) -> None:
    # |u| ≤ 0.1 cannot hold x ≤ 1 against an exogenous push of 0.3 per step: infeasible when hard
    kwargs = dict(A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=10, u_min=-0.1, u_max=0.1,
                  x_min=-1.0, x_max=1.0, E=[[1.0]])
    x0 = torch.tensor([[0.5], [0.0], [0.9]], dtype=torch.float64)
    ref = torch.full((3, 10, 1), 0.3, dtype=torch.float64)
    ref[1] = 0.0  # feasible row
    qp = make("controller", "mpc_qp", **kwargs, soft_state_bounds=True, state_penalty=50.0)
    x, u = qp.solve(x0, ref)
    layer = make("controller", "mpc_cvxpylayers", **kwargs, soft_state_bounds=True, state_penalty=50.0)
    _, u_layer = layer.solve(x0, ref)
    torch.testing.assert_close(u_layer, u, atol=1e-6, rtol=0)
    # the violation is what the slack reports, and the controls push back as hard as allowed
    viol = (x[:, 1:, 0] - 1.0).clamp_min(0).amax(1)
    torch.testing.assert_close(qp.last_info["slack"], viol, atol=1e-8, rtol=0)
    assert viol[0] > 0.5 and viol[1] == 0
    torch.testing.assert_close(u[0], torch.full_like(u[0], 0.1), atol=1e-8, rtol=0)
    # independent check of the penalised problem: cvxpy with an explicit max(0, ·) penalty
    import cvxpy as cp

    for i in range(3):
        xs = cp.Variable(11)
        us = cp.Variable(10)
        r = ref[i, :, 0].numpy()
        cons = [xs[0] == x0[i, 0].item(), xs[1:] == xs[:-1] - us + r, cp.abs(us) <= 0.1]
        viol_i = cp.pos(xs[1:] - 1.0) + cp.pos(-1.0 - xs[1:])
        cost = cp.sum_squares(xs[1:] - r) + cp.sum_squares(us) + 50.0 * cp.sum(viol_i)
        cp.Problem(cp.Minimize(cost), cons).solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        assert np.abs(us.value - u[i, :, 0].numpy()).max() < 1e-5


def test_cvxpylayers_falls_back_to_mpc_qp_and_counts(lib) -> None:
    case = lib.lane_change_case()
    x0, ref = case.draw(5, seed=6)
    _, u_qp = make("controller", "mpc_qp", **case.kwargs).solve(x0, ref)
    starved = make("controller", "mpc_cvxpylayers", **case.kwargs, solver_args={"max_iter": 2})
    with pytest.warns(SolverFallbackWarning, match=r"failed for 5 of 5 row\(s\).*mpc_qp"):
        _, u = starved.solve(x0, ref)
    torch.testing.assert_close(u, u_qp, atol=1e-9, rtol=0)
    assert bool(starved.last_info["fallback"].all())

    strict = make("controller", "mpc_cvxpylayers", **case.kwargs, solver_args={"max_iter": 2}, fallback=False)
    with pytest.raises(SolverFailedError, match=r"batch row\(s\) 0, 1, 2, 3, 4.*fallback=True"):
        strict.solve(x0, ref)


def test_cvxpylayers_reports_its_raw_accuracy(lib) -> None:
    case = lib.lane_change_case()
    x0, ref = case.draw(6, seed=7)
    ctrl = make("controller", "mpc_cvxpylayers", **case.kwargs)
    ctrl.solve(x0, ref)
    raw = ctrl.last_info["raw_error"]
    print(f"cvxpylayers before polish: max |Δu| = {float(raw.max()):.2e}")
    assert not bool(ctrl.last_info["fallback"].any())
    assert float(raw.max()) < 1e-3
