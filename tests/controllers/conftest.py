"""Shared cases for the controller tests: the paper's two MPCs, instance generators, a cvxpy oracle.

Instances are drawn so that bounds bind for a good share of rows (the agreement tests report
the share): ARIMA references wander off a random walk far enough that |u| ≤ 0.5 or
|x| ≤ 1.5 binds; lane-change references ask for a lane change in 2 s (|ay| ≤ 1 binds) and a
speed change (ax, and vx ≤ 32 m/s, bind).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable

import numpy as np
import pytest
import torch

from robustgame.controllers.dynamics import double_integrator
from robustgame.errors import ConfigError
from robustgame.registry import make

# the benchmark problems (benchmarks/benchmark_problems.py) are shared with benchmarks/mpc.py
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))


@dataclass
class Case:
    """A problem (keyword arguments of ``make``) and a generator of instances ``(x0, reference)``."""

    name: str
    kwargs: dict[str, Any]
    draw: Callable[[int, int], tuple[torch.Tensor, torch.Tensor]]

    def unbounded(self) -> dict[str, Any]:
        return {k: v for k, v in self.kwargs.items() if k not in ("u_min", "u_max", "x_min", "x_max")}


def _arima_draw(N: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x0 = torch.ones(N, 1, dtype=torch.float64)
    level = 1.0 + 1.5 * (torch.rand(N, 1, 1, generator=g, dtype=torch.float64) - 0.5)
    walk = torch.cumsum(0.25 * torch.randn(N, 25, 1, generator=g, dtype=torch.float64), 1)
    return x0, level + walk


def _lane_draw(N: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    F, dt = 20, 0.1
    vx0 = 22.0 + 8.0 * torch.rand(N, generator=g, dtype=torch.float64)
    lane0 = 3.5 * torch.randint(0, 2, (N,), generator=g).to(torch.float64)
    x0 = torch.stack([torch.zeros(N, dtype=torch.float64), lane0, vx0, torch.zeros(N, dtype=torch.float64)], 1)
    x0[:, 1] += 0.3 * torch.randn(N, generator=g, dtype=torch.float64)
    t = dt * torch.arange(1, F + 1, dtype=torch.float64)
    v_ref = vx0 + 6.0 * torch.randn(N, generator=g, dtype=torch.float64)
    lane_ref = 3.5 - lane0  # swap lanes
    ref = torch.stack(
        [
            (v_ref[:, None] * t).expand(N, F),
            lane_ref[:, None].expand(N, F),
            v_ref[:, None].expand(N, F),
            torch.zeros(N, F, dtype=torch.float64),
        ],
        -1,
    )
    return x0, ref.clone()


def arima_case(E: float | None = None) -> Case:
    kwargs: dict[str, Any] = dict(
        A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=25, u_min=-0.5, u_max=0.5, x_min=-1.5, x_max=1.5
    )
    if E is not None:
        kwargs["E"] = [[E]]
    return Case("arima" if E is None else "arima_exogenous", kwargs, _arima_draw)


def lane_change_case() -> Case:
    A, B = double_integrator(0.1)
    inf = float("inf")
    kwargs = dict(
        A=A, B=B, Q=torch.eye(4), R=torch.eye(2), horizon=20,
        u_min=[-3.0, -1.0], u_max=[3.0, 1.0], x_min=[-inf, -inf, 0.0, -inf], x_max=[inf, inf, 32.0, inf],
    )
    return Case("lane_change", kwargs, _lane_draw)


@pytest.fixture(params=["arima", "lane_change"])
def case(request: pytest.FixtureRequest) -> Case:
    return arima_case() if request.param == "arima" else lane_change_case()


def make_for_case(name: str, case: Case, **extra: Any) -> Any:
    """The controller ``name`` on the case; controllers that reject bounds get the unbounded problem."""
    try:
        return make("controller", name, **case.kwargs, **extra)
    except ConfigError as exc:
        if "bound" not in str(exc):
            raise
        return make("controller", name, **case.unbounded(), **extra)


def cvxpy_oracle(kwargs: dict[str, Any], x0: torch.Tensor, reference: torch.Tensor) -> np.ndarray:
    """Controls ``[N, F, m]`` from cvxpy directly (states as variables, Clarabel's QP path, tight)."""
    import cvxpy as cp

    A = np.asarray(torch.as_tensor(kwargs["A"], dtype=torch.float64))
    B = np.asarray(torch.as_tensor(kwargs["B"], dtype=torch.float64))
    Q = np.asarray(torch.as_tensor(kwargs["Q"], dtype=torch.float64))
    R = np.asarray(torch.as_tensor(kwargs["R"], dtype=torch.float64))
    E = np.asarray(torch.as_tensor(kwargs.get("E", np.zeros((A.shape[0], Q.shape[0]))), dtype=torch.float64))
    F = kwargs["horizon"]
    n, m = B.shape

    def bound(key: str, size: int, fill: float) -> np.ndarray:
        v = kwargs.get(key)
        return np.full(size, fill) if v is None else np.broadcast_to(np.asarray(v, dtype=float), (size,))

    umin, umax = bound("u_min", m, -np.inf), bound("u_max", m, np.inf)
    xmin, xmax = bound("x_min", n, -np.inf), bound("x_max", n, np.inf)
    out = []
    for i in range(x0.shape[0]):
        xi, ri = x0[i].numpy(), reference[i].numpy()
        x = [cp.Constant(xi)]
        u = [cp.Variable(m) for _ in range(F)]
        cons = []
        cost = 0
        for t in range(F):
            x.append(cp.Variable(n))
            cons.append(x[t + 1] == A @ x[t] + B @ u[t] + E @ ri[t])
            cost += cp.quad_form(u[t], R) + cp.quad_form(x[t + 1] - ri[t], Q)
            for j in range(m):
                if np.isfinite(umin[j]):
                    cons.append(u[t][j] >= umin[j])
                if np.isfinite(umax[j]):
                    cons.append(u[t][j] <= umax[j])
            for j in range(n):
                if np.isfinite(xmin[j]):
                    cons.append(x[t + 1][j] >= xmin[j])
                if np.isfinite(xmax[j]):
                    cons.append(x[t + 1][j] <= xmax[j])
        prob = cp.Problem(cp.Minimize(cost), cons)
        prob.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, max_iter=500)
        assert prob.status == "optimal", prob.status
        out.append(np.stack([ut.value for ut in u]))
    return np.stack(out)


def binding_share(
    kwargs: dict[str, Any], x0: torch.Tensor, reference: torch.Tensor, u: np.ndarray, tol: float = 1e-6
) -> float:
    """Share of rows where some bound is within ``tol`` of tight at the plan ``u``."""
    from robustgame.controllers.problem import MPCProblem

    keys = ("A", "B", "Q", "R", "horizon", "u_min", "u_max", "x_min", "x_max", "Qf", "C", "E")
    p = MPCProblem.create(**{k: kwargs[k] for k in keys if k in kwargs})
    ut = torch.as_tensor(u)
    x = p.rollout(x0, ut, reference)[:, 1:]
    tight_u = ((ut - p.u_min).abs() < tol) | ((ut - p.u_max).abs() < tol)
    tight_x = ((x - p.x_min).abs() < tol) | ((x - p.x_max).abs() < tol)
    return float((tight_u.flatten(1).any(1) | tight_x.flatten(1).any(1)).double().mean())


@pytest.fixture
def lib() -> SimpleNamespace:
    """The helpers above, for test modules (conftest modules are not imported by name)."""
    return SimpleNamespace(
        arima_case=arima_case,
        lane_change_case=lane_change_case,
        make_for_case=make_for_case,
        cvxpy_oracle=cvxpy_oracle,
        binding_share=binding_share,
    )
