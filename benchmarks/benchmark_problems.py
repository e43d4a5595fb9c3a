"""The two paper MPC problems with bounds that bind, and reproducible instances of them.

Shared by ``benchmarks/mpc.py`` and the native controller's tests (which put ``benchmarks/`` on the path), so that the benchmark
measures the very instances the tests check. Bounds bind on most rows:

* ARIMA (design §4): n = m = 1, A = 1, B = −1, Q = R = 1, F = 25, |u| ≤ 0.5, |x| ≤ 1.5;
  references move from x0 towards levels in [−3, 3].
* lane change: the ego double integrator (dt = 0.1, Q = I4, R = I2, F = 20) with
  |ax| ≤ 2, |ay| ≤ 1, 0 ≤ vx ≤ 30, |vy| ≤ 1; references change lanes (minimum jerk over 2 s)
  and speed.
* robot (``robot_problem(k, F)``): k decoupled double integrators (n = 2k, m = k, dt = 0.1,
  Q = I, R = I), |u| ≤ 1, optionally |v| ≤ 2; references are random walks (steps 0.3·N(0, 1))
  and x0 ~ 3·N(0, 1) (velocities within ±1.5 with state bounds), so a bound binds on every row
  and the largest active sets hold most of the horizon's controls. The scaling benchmark's
  problem (``benchmarks/scale.py``).
"""

from __future__ import annotations

from typing import Any, Callable

import torch

from robustgame.controllers.dynamics import double_integrator

__all__ = ["arima_problem", "arima_draw", "lane_change_problem", "lane_change_draw", "robot_problem", "robot_draw", "PROBLEMS"]

INF = float("inf")


def arima_problem(**extra: Any) -> dict[str, Any]:
    """Controller keyword arguments of the ARIMA problem (``extra`` adds or replaces some)."""
    return {**dict(A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=25, u_min=-0.5, u_max=0.5,
                   x_min=-1.5, x_max=1.5), **extra}


def arima_draw(N: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(x0 [N, 1], reference [N, 25, 1])``, float64: levels far enough from x0 that |u| ≤ 0.5
    binds early and |x| ≤ 1.5 binds later."""
    g = torch.Generator().manual_seed(seed)
    d = torch.float64
    x0 = (1.0 + 0.3 * torch.randn(N, 1, generator=g, dtype=d)).clamp(-1.4, 1.4)
    level = 6 * torch.rand(N, 1, generator=g, dtype=d) - 3
    rate = 0.3 + 1.2 * torch.rand(N, 1, generator=g, dtype=d)
    t = torch.arange(1, 26, dtype=d)
    ref = x0 + (level - x0) * (1 - torch.exp(-rate * t)) + 0.05 * torch.randn(N, 25, generator=g, dtype=d).cumsum(1)
    return x0, ref.unsqueeze(-1)


def lane_change_problem(**extra: Any) -> dict[str, Any]:
    """Controller keyword arguments of the lane-change problem (``extra`` adds or replaces some)."""
    A, B = double_integrator(0.1)
    return {**dict(A=A, B=B, Q=torch.eye(4), R=torch.eye(2), horizon=20, u_min=[-2.0, -1.0], u_max=[2.0, 1.0],
                   x_min=[-INF, -INF, 0.0, -1.0], x_max=[INF, INF, 30.0, 1.0]), **extra}


def lane_change_draw(N: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(x0 [N, 4], reference [N, 20, 4])``, float64: a lane change (minimum-jerk lateral
    reference over 2 s) with a speed change."""
    g = torch.Generator().manual_seed(seed)
    d = torch.float64
    v0 = 20 + 10 * torch.rand(N, 1, generator=g, dtype=d)
    vref = v0 + 8 * torch.rand(N, 1, generator=g, dtype=d) - 4
    lane = 3.5 * torch.sign(torch.randn(N, 1, generator=g, dtype=d))
    x0 = torch.cat([torch.zeros(N, 1, dtype=d), 0.3 * torch.randn(N, 1, generator=g, dtype=d),
                    v0.clamp(max=29.9), 0.2 * torch.randn(N, 1, generator=g, dtype=d)], 1)
    s = torch.arange(1, 21, dtype=d) * 0.1 / 2.0
    blend, dblend = 10 * s**3 - 15 * s**4 + 6 * s**5, (30 * s**2 - 60 * s**3 + 30 * s**4) / 2.0
    t = torch.arange(1, 21, dtype=d) * 0.1
    ref = torch.stack([vref * t, lane * blend, vref.expand(N, 20), lane * dblend], -1)
    return x0, ref


def robot_problem(k: int = 6, horizon: int = 50, state_bounds: bool = False, **extra: Any) -> dict[str, Any]:
    """Controller keyword arguments of k decoupled double integrators (n = 2k, m = k), |u| ≤ 1 and,
    with ``state_bounds``, |v| ≤ 2 on every velocity."""
    A, B = double_integrator(0.1, k)
    kw: dict[str, Any] = dict(A=A, B=B, Q=torch.eye(2 * k), R=torch.eye(k), horizon=horizon, u_min=-1.0, u_max=1.0)
    if state_bounds:
        kw.update(x_min=[-INF] * k + [-2.0] * k, x_max=[INF] * k + [2.0] * k)
    return {**kw, **extra}


def robot_draw(N: int, seed: int, k: int = 6, horizon: int = 50, state_bounds: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """``(x0 [N, 2k], reference [N, F, 2k])``, float64: x0 ~ 3·N(0, 1) (velocities clamped to ±1.5
    with state bounds, so that x0 lies in the box) and random-walk references (steps 0.3·N(0, 1))."""
    g = torch.Generator().manual_seed(seed)
    d = torch.float64
    x0 = 3 * torch.randn(N, 2 * k, generator=g, dtype=d)
    if state_bounds:
        x0[:, k:] = x0[:, k:].clamp(-1.5, 1.5)
    ref = 0.3 * torch.randn(N, horizon, 2 * k, generator=g, dtype=d).cumsum(1)
    return x0, ref


#: name -> (controller keyword arguments, instance drawer)
PROBLEMS: dict[str, tuple[Callable[..., dict[str, Any]], Callable[[int, int], tuple[torch.Tensor, torch.Tensor]]]] = {
    "arima": (arima_problem, arima_draw),
    "lane_change": (lane_change_problem, lane_change_draw),
}
