"""The controller contract, for every registered controller: shapes, dtypes, keys, gradients."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.controllers import ControllerBase
from robustgame.registry import available, make

NAMES = available("controller")


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_solve_shapes_dtype_and_dynamics(lib, case, name: str, dtype: torch.dtype) -> None:
    ctrl = lib.make_for_case(name, case)
    assert isinstance(ctrl, ControllerBase)
    x0, ref = case.draw(4, seed=21)
    x, u = ctrl.solve(x0.to(dtype), ref.to(dtype))
    F, n = ref.shape[1], x0.shape[1]
    m = torch.as_tensor(case.kwargs["B"]).shape[1]
    assert x.shape == (4, F + 1, n) and u.shape == (4, F, m)
    assert x.dtype == dtype and u.dtype == dtype
    torch.testing.assert_close(x[:, 0], x0.to(dtype))
    roll = ctrl.problem.rollout(x0, u.double(), ref)
    tol = 1e-9 if dtype == torch.float64 else 1e-3
    torch.testing.assert_close(x.double(), roll, atol=tol * (1 + roll.abs().max().item()), rtol=0)
    # bounds hold (when the controller accepts them)
    p = ctrl.problem
    assert bool((u.double() >= p.u_min - 1e-6).all() and (u.double() <= p.u_max + 1e-6).all())
    assert bool((x[:, 1:].double() >= p.x_min - 1e-6).all() and (x[:, 1:].double() <= p.x_max + 1e-6).all())


@pytest.mark.parametrize("name", NAMES)
def test_rows_are_independent(lib, name: str) -> None:
    case = lib.arima_case()
    ctrl = lib.make_for_case(name, case)
    x0, ref = case.draw(5, seed=22)
    _, u = ctrl.solve(x0, ref)
    _, u2 = ctrl.solve(x0[2:4], ref[2:4])
    torch.testing.assert_close(u2, u[2:4], atol=1e-9, rtol=0)


@pytest.mark.parametrize("name", NAMES)
def test_tensordict_form_and_renamed_keys(lib, name: str) -> None:
    case = lib.arima_case()
    x0, ref = case.draw(3, seed=23)
    ctrl = lib.make_for_case(name, case)
    td = TensorDict({keys.X0: x0, keys.FORECAST: ref}, batch_size=[3])
    out = ctrl(td)
    x, u = ctrl.solve(x0, ref)
    torch.testing.assert_close(out.get(keys.PLAN_U), u)
    torch.testing.assert_close(out.get(keys.PLAN_X), x)

    renamed = lib.make_for_case(name, case, in_keys=["start", ("truth", "future")], out_keys=["states", "controls"])
    td = TensorDict({"start": x0, "truth": {"future": ref}}, batch_size=[3])
    out = renamed(td)
    torch.testing.assert_close(out.get("controls"), u)
    torch.testing.assert_close(out.get("states"), x)


@pytest.mark.parametrize("name", NAMES)
def test_differentiable_in_x0_and_reference(lib, name: str) -> None:
    case = lib.lane_change_case()
    ctrl = lib.make_for_case(name, case)
    x0, ref = case.draw(2, seed=24)
    x0 = x0.float().requires_grad_(True)
    ref = ref.float().requires_grad_(True)
    x, u = ctrl.solve(x0, ref)
    (x.square().sum() + u.sum()).backward()
    assert x0.grad is not None and ref.grad is not None
    assert x0.grad.dtype == torch.float32 and torch.isfinite(ref.grad).all()
    assert ref.grad.abs().sum() > 0


def test_make_accepts_nested_lists_and_tensors_alike(lib) -> None:
    case = lib.lane_change_case()
    as_lists = {k: (v.tolist() if isinstance(v, torch.Tensor) else v) for k, v in case.kwargs.items()}
    x0, ref = case.draw(3, seed=25)
    _, u_t = make("controller", "mpc_qp", **case.kwargs).solve(x0, ref)
    _, u_l = make("controller", "mpc_qp", **as_lists).solve(x0, ref)
    torch.testing.assert_close(u_l, u_t)


@pytest.mark.parametrize("name", ["lq_tracking", "mpc_qp", "mpc_cvxpylayers"])
def test_empty_batch(lib, name: str) -> None:
    case = lib.arima_case()
    ctrl = lib.make_for_case(name, case)
    x, u = ctrl.solve(torch.zeros(0, 1), torch.zeros(0, 25, 1))
    assert x.shape == (0, 26, 1) and u.shape == (0, 25, 1) and u.dtype == torch.float32
