"""Contract check of controllers: ``(x0 [N, n], reference [N, F, q]) -> (x [N, F+1, n], u [N, F, m])``."""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.errors import ConfigError, InvalidInputError, ShapeError
from robustgame.testing._common import Check, guarded, generator

__all__ = ["check_controller", "default_problems"]


def default_problems() -> list[dict[str, Any]]:
    """Two small problems with binding bounds: the ARIMA scalar MPC (A = Q = R = 1, B = −1) and the
    lane change's double integrator (n = 4, m = 2)."""
    dt, inf = 0.1, float("inf")
    A = [[1.0, 0.0, dt, 0.0], [0.0, 1.0, 0.0, dt], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    B = [[0.5 * dt * dt, 0.0], [0.0, 0.5 * dt * dt], [dt, 0.0], [0.0, dt]]
    eye = torch.eye(4).tolist()
    return [
        dict(A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=6, u_min=-0.5, u_max=0.5, x_min=-1.5, x_max=1.5),
        dict(A=A, B=B, Q=eye, R=torch.eye(2).tolist(), horizon=5, u_min=[-3.0, -1.0], u_max=[3.0, 1.0],
             x_min=[-inf, -inf, 0.0, -inf], x_max=[inf, inf, 32.0, inf]),
    ]


_BOUNDS = ("u_min", "u_max", "x_min", "x_max")


def _draw(problem, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """x0 inside the state box and a reference that asks for more than the bounds allow."""
    g = generator(seed)
    lo, hi = problem.x_min.double(), problem.x_max.double()
    x0 = torch.minimum(torch.maximum(0.5 * torch.randn(n, problem.n, generator=g, dtype=torch.float64), lo), hi)
    ref = 2.0 * torch.randn(n, problem.horizon, problem.q, generator=g, dtype=torch.float64).cumsum(1)
    return x0, ref


@guarded
def check_controller(controller: str | Callable[..., Any], problems: Sequence[Mapping[str, Any]] | None = None, *,
                     device: str | torch.device = "cpu", **kwargs: Any) -> None:
    """Check a controller on each problem (default: :func:`default_problems`).

    Shapes and dtypes (float32, float64); ``x[:, 0] = x0``; the plan obeys the dynamics
    (``problem.rollout``) and the bounds; deterministic; rows independent; the TensorDict form
    with default and renamed keys; differentiable in x0 and the reference; an empty batch; a
    ``ShapeError`` on a wrong shape and an ``InvalidInputError`` on NaN. A controller that
    rejects bounds (a ``ConfigError`` that says so) is checked on the unbounded problem.

    Args:
        controller: a registered name or a class taking the problem's keyword arguments.
        problems: problem data as keyword arguments (``A, B, Q, R, horizon``, bounds, ...).
        **kwargs: further construction arguments (backend options).

    Raises:
        AssertionError: naming the controller and what failed.
    """
    for i, data in enumerate(problems if problems is not None else default_problems()):
        c = Check("controller", controller, {**dict(data), **kwargs})
        c.where += f" on problem {i} (n = {len(data['A'])})"
        try:
            ctrl = c.build_raw()
        except ConfigError as exc:
            if "bound" not in str(exc):
                c.fail(f"could not be built: {exc}")
            c.defaults = {k: v for k, v in c.defaults.items() if k not in _BOUNDS}
            ctrl = c.build()
        except Exception as exc:
            c.fail(f"could not be built: {type(exc).__name__}: {exc}")
        _check_one(c, ctrl, device)


def _check_one(c: Check, ctrl: Any, device: str | torch.device) -> None:
    p = ctrl.problem
    F, n, m = p.horizon, p.n, p.m
    x0, ref = _draw(p, 4, seed=21)
    c.section("shapes, dynamics and bounds")
    for dtype in (torch.float32, torch.float64):
        x, u = ctrl.solve(x0.to(dtype), ref.to(dtype))
        c.require(tuple(x.shape) == (4, F + 1, n) and tuple(u.shape) == (4, F, m),
                  f"solve must return x [N, F+1, n] = [4, {F + 1}, {n}] and u [N, F, m] = [4, {F}, {m}], got "
                  f"{list(x.shape)}, {list(u.shape)}")
        c.require(x.dtype == dtype and u.dtype == dtype, f"{dtype} inputs gave {x.dtype}, {u.dtype}")
        c.close(x[:, 0], x0.to(dtype), "x[:, 0] must be x0")
        roll = p.rollout(x0, u.double(), ref)
        tol = (1e-8 if dtype == torch.float64 else 1e-3) * (1 + float(roll.abs().max()))
        c.close(x.double(), roll, f"the planned states must follow the dynamics from x0 ({dtype})", atol=tol, rtol=0)
        ud, xd = u.double(), x[:, 1:].double()
        c.require(((ud >= p.u_min - 1e-5) & (ud <= p.u_max + 1e-5)).all(), f"u leaves [u_min, u_max] ({dtype})")
        c.require(((xd >= p.x_min - 1e-5) & (xd <= p.x_max + 1e-5)).all(), f"x leaves [x_min, x_max] ({dtype})")

    c.section("determinism and rows")
    x, u = ctrl.solve(x0, ref)
    x2, u2 = ctrl.solve(x0, ref)
    c.close(u2, u, "two solves of the same instance differ", atol=1e-10, rtol=0)
    _, u_rows = ctrl.solve(x0[1:3], ref[1:3])
    c.close(u_rows, u[1:3], "a row's plan must not depend on the other rows", atol=1e-7, rtol=0)

    c.section("TensorDict form")
    out = ctrl(TensorDict({keys.X0: x0, keys.FORECAST: ref}, batch_size=[4]))
    c.close(out.get(keys.PLAN_U), u, "ctrl(td) must write solve's u under ('plan', 'u')")
    c.close(out.get(keys.PLAN_X), x, "ctrl(td) must write solve's x under ('plan', 'x')")
    renamed = c.build(in_keys=["start", ("truth", "future")], out_keys=["states", "controls"])
    out = renamed(TensorDict({"start": x0, "truth": {"future": ref}}, batch_size=[4]))
    c.close(out.get("controls"), u, "in_keys/out_keys must rename what is read and written")

    c.section("gradients")
    xg = x0[:2].float().requires_grad_(True)
    rg = ref[:2].float().requires_grad_(True)
    xs, us = ctrl.solve(xg, rg)
    (xs.square().sum() + us.sum()).backward()
    c.require(xg.grad is not None and rg.grad is not None, "no gradient reaches x0 or the reference")
    c.require(torch.isfinite(rg.grad).all() and rg.grad.abs().sum() > 0, "the reference's gradient is 0 or not finite")
    c.require(rg.grad.dtype == torch.float32, "a float32 reference must get a float32 gradient")

    c.section("empty batch and bad input")
    xe, ue = ctrl.solve(torch.zeros(0, n), torch.zeros(0, F, p.q))
    c.require(tuple(xe.shape) == (0, F + 1, n) and tuple(ue.shape) == (0, F, m) and ue.dtype == torch.float32,
              f"an empty float32 batch must give empty float32 plans, got {list(xe.shape)}, {list(ue.shape)}, "
              f"{ue.dtype}")
    with c.raises(ShapeError, "x0 with the wrong n", match=r"x0"):
        ctrl.solve(torch.zeros(2, n + 1), ref[:2])
    with c.raises(ShapeError, "a reference with the wrong horizon"):
        ctrl.solve(x0[:2], ref[:2, :-1])
    bad = ref[:2].clone()
    bad[1, 0, 0] = float("nan")
    with c.raises(InvalidInputError, "a reference with NaN", match="NaN"):
        ctrl.solve(x0[:2], bad)

    if torch.device(device).type != "cpu":
        c.section(f"device {device}")
        d = c.build()
        d = d.to(device) if isinstance(d, torch.nn.Module) else d
        xd, ud = d.solve(x0.to(device), ref.to(device))
        c.require(ud.device.type == torch.device(device).type, f"plan on {ud.device}, expected {device}")
        c.close(ud.cpu(), u, f"the plan on {device} must match the CPU plan", atol=1e-6, rtol=1e-6)
