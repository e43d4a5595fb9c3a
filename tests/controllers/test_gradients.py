"""Gradients: check_gradients passes for every registered controller and can fail."""

from __future__ import annotations

import pytest
import torch

from robustgame.controllers import GradientCheck, check_gradients
from robustgame.registry import available, make


@pytest.mark.parametrize("name", available("controller"))
def test_gradients_match_finite_differences(lib, case, name: str) -> None:
    ctrl = lib.make_for_case(name, case)
    x0, ref = case.draw(3, seed=11)
    result = check_gradients(ctrl, x0, ref, eps=1e-6, tol=1e-4)
    print(f"{name} on {case.name}: {result}")
    assert isinstance(result, GradientCheck)
    assert result.passed, str(result)
    assert result.grad.shape == result.fd_grad.shape == (3, x0.shape[1] + ref[0].numel())
    assert result.grad.abs().max() > 0.1  # a real gradient, not a vacuous pass


@pytest.mark.parametrize("name", ["mpc_qp", "mpc_cvxpylayers"])
def test_soft_bounds_gradient_with_active_slack(name: str) -> None:
    kwargs = dict(A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=10, u_min=-0.1, u_max=0.1,
                  x_min=-1.0, x_max=1.0, E=[[1.0]])
    ctrl = make("controller", name, **kwargs, soft_state_bounds=True, state_penalty=50.0)
    x0 = torch.tensor([[0.5], [0.2], [1.3]], dtype=torch.float64)  # the last starts outside the box
    ref = 0.3 + 0.05 * torch.randn(3, 10, 1, dtype=torch.float64)
    x, _ = ctrl.solve(x0, ref)
    assert float((x[:, 1:] - 1.0).amax((1, 2)).min()) > 0.1  # the bounds are violated in every row
    result = check_gradients(ctrl, x0, ref)
    assert result.passed, str(result)


class _WrongGradient(torch.autograd.Function):
    """Identity whose backward is 5 % too large."""

    @staticmethod
    def forward(ctx, u):  # type: ignore[override]
        return u.clone()

    @staticmethod
    def backward(ctx, g):  # type: ignore[override]
        return 1.05 * g


def test_check_fails_on_a_wrong_gradient(lib) -> None:
    case = lib.arima_case()
    inner = make("controller", "lq_tracking", **case.unbounded())

    def wrong(x0, ref):
        x, u = inner.solve(x0, ref)
        return x, _WrongGradient.apply(u)

    x0, ref = case.draw(3, seed=12)
    assert check_gradients(inner, x0, ref).passed
    result = check_gradients(wrong, x0, ref)
    assert not result.passed
    assert result.max_rel_error > 1e-3
    assert "FAILED" in str(result)


def test_check_catches_cvxpylayers_inexact_derivative(lib) -> None:
    # cvxpylayers' default iterative derivative ("lsqr") is tens of percent off on the lane
    # change (checked against central differences); the check must see it
    case = lib.lane_change_case()
    x0, ref = case.draw(3, seed=1)
    ctrl = make("controller", "mpc_cvxpylayers", **case.kwargs, derivative_args={"mode": "lsqr"})
    result = check_gradients(ctrl, x0, ref)
    assert not result.passed
    assert result.max_rel_error > 1e-2


def test_check_fails_when_rows_are_coupled(lib) -> None:
    case = lib.arima_case()
    inner = make("controller", "lq_tracking", **case.unbounded())

    def coupled(x0, ref):  # row 0's plan depends on row 1's start: breaks the contract
        x, u = inner.solve(x0, ref)
        return x, u + 0.5 * x0.roll(1, 0)[:, None, :]

    x0, ref = case.draw(3, seed=13)
    x0 = x0 + torch.arange(3, dtype=torch.float64)[:, None]
    assert not check_gradients(coupled, x0, ref).passed


@pytest.mark.parametrize("soft", [False, True])
def test_mpc_qp_backward_is_the_native_core_and_twice_differentiable(lib, case, soft: bool) -> None:
    """mpc_qp's backward is the torch active-set map mpc_native uses: the same gradient and the same
    Hessian-vector product (its numpy KKT backward was first-order only)."""
    x0, ref = case.draw(12, 4)
    out = []
    for name in ("mpc_qp", "mpc_native"):
        r = ref.clone().requires_grad_(True)
        _, u = lib.make_for_case(name, case, soft_state_bounds=soft).solve(x0, r)
        (g,) = torch.autograd.grad((u**2).sum() + u.sum(), r, create_graph=True)
        (hv,) = torch.autograd.grad((g * torch.linspace(0, 1, g.numel(), dtype=g.dtype).reshape(g.shape)).sum(), r)
        out.append((g.detach(), hv))
    torch.testing.assert_close(out[0][0], out[1][0], atol=1e-9, rtol=0)
    torch.testing.assert_close(out[0][1], out[1][1], atol=1e-9, rtol=0)
