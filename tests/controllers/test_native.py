"""``mpc_native`` against independent computations: cvxpy, finite differences, closed forms."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.controllers import check_gradients
from benchmark_problems import (  # benchmarks/, on the path through conftest.py
    PROBLEMS, arima_draw, arima_problem, lane_change_draw, lane_change_problem,
)
from robustgame.controllers.native import NativeMPC
from robustgame.errors import InfeasibleProblemError, InvalidInputError
from robustgame.registry import available, make

INF = float("inf")


CASES = PROBLEMS  # the benchmark's instances: what it times is what these tests check


# -- an independent oracle: cvxpy on the uncondensed problem --------------------------------------
def _sqrt_psd(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(M)
    return (V * np.sqrt(np.clip(w, 0, None))) @ V.T


class CvxpyOracle:
    """The MPC problem written directly in cvxpy (states as variables), parameters x0 and r."""

    def __init__(self, kw: dict[str, Any], soft_penalty: float | None = None) -> None:
        import cvxpy as cp

        A = np.asarray(torch.as_tensor(kw["A"], dtype=torch.float64))
        B = np.asarray(torch.as_tensor(kw["B"], dtype=torch.float64))
        n, m = B.shape
        C = np.asarray(torch.as_tensor(kw.get("C", np.eye(n)), dtype=torch.float64))
        q = C.shape[0]
        Q = np.asarray(torch.as_tensor(kw["Q"], dtype=torch.float64))
        Qf = np.asarray(torch.as_tensor(kw.get("Qf", Q), dtype=torch.float64))
        R = np.asarray(torch.as_tensor(kw["R"], dtype=torch.float64))
        E = np.asarray(torch.as_tensor(kw.get("E", np.zeros((n, q))), dtype=torch.float64))
        F = kw["horizon"]

        def bound(key: str, size: int, fill: float) -> np.ndarray:
            v = kw.get(key)
            return np.full(size, fill) if v is None else np.broadcast_to(np.asarray(v, dtype=float), (size,))

        umin, umax = bound("u_min", m, -INF), bound("u_max", m, INF)
        xmin, xmax = bound("x_min", n, -INF), bound("x_max", n, INF)
        self.x0 = cp.Parameter(n)
        self.r = cp.Parameter((F, q))
        self.x = cp.Variable((F + 1, n))
        self.u = cp.Variable((F, m))
        cons = [self.x[0] == self.x0]
        cost = 0
        for t in range(F):
            cons.append(self.x[t + 1] == A @ self.x[t] + B @ self.u[t] + E @ self.r[t])
            e = C @ self.x[t + 1] - self.r[t]
            cost += cp.sum_squares(_sqrt_psd(Qf if t == F - 1 else Q) @ e) + cp.sum_squares(_sqrt_psd(R) @ self.u[t])
        for j in range(m):
            if np.isfinite(umin[j]):
                cons.append(self.u[:, j] >= umin[j])
            if np.isfinite(umax[j]):
                cons.append(self.u[:, j] <= umax[j])
        for j in range(n):
            if soft_penalty is not None:  # exact penalty Σ_t max(0, x − x_max, x_min − x)
                if np.isfinite(xmin[j]):
                    cost += soft_penalty * cp.sum(cp.pos(xmin[j] - self.x[1:, j]))
                if np.isfinite(xmax[j]):
                    cost += soft_penalty * cp.sum(cp.pos(self.x[1:, j] - xmax[j]))
                continue
            if np.isfinite(xmin[j]):
                cons.append(self.x[1:, j] >= xmin[j])
            if np.isfinite(xmax[j]):
                cons.append(self.x[1:, j] <= xmax[j])
        self.prob = cp.Problem(cp.Minimize(cost), cons)

    def __call__(self, x0: torch.Tensor, ref: torch.Tensor) -> tuple[np.ndarray, np.ndarray, list[str]]:
        us, costs, status = [], [], []
        for i in range(x0.shape[0]):
            self.x0.value, self.r.value = x0[i].numpy(), ref[i].numpy()
            self.prob.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, max_iter=500)
            status.append(self.prob.status)
            us.append(self.u.value if self.u.value is not None else np.full(self.u.shape, np.nan))
            costs.append(self.prob.value)
        return np.stack(us), np.asarray(costs), status


def active_share(ctrl: NativeMPC, x: torch.Tensor, u: torch.Tensor, tol: float = 1e-7) -> float:
    p = ctrl.problem
    tu = ((u - p.u_min).abs() < tol) | ((u - p.u_max).abs() < tol)
    tx = ((x[:, 1:] - p.x_min).abs() < tol) | ((x[:, 1:] - p.x_max).abs() < tol)
    return float((tu.flatten(1).any(1) | tx.flatten(1).any(1)).double().mean())


# -- agreement and exactness -----------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CASES))
def test_agrees_with_cvxpy_and_reports_active_share(name: str) -> None:
    kw_fn, draw = CASES[name]
    kw = kw_fn()
    ctrl = make("controller", "mpc_native", **kw)
    x0, ref = draw(40, seed=1)
    x, u = ctrl.solve(x0, ref)
    u_cvx, cost_cvx, status = CvxpyOracle(kw)(x0, ref)
    assert all(s == "optimal" for s in status)
    share = active_share(ctrl, x, u)
    print(f"{name}: bounds active on {share:.0%} of rows (solver: {ctrl.last_stats.active_share:.0%})")
    assert share >= 0.5, "the test instances should make bounds bind on most rows"
    assert ctrl.last_stats.active_share == pytest.approx(share, abs=0.05)
    np.testing.assert_allclose(u.numpy(), u_cvx, atol=1e-6, rtol=0)
    # the plan's cost is the optimal value (cvxpy's value is the full MPC cost)
    cost = ctrl.problem.cost(x, u, ref).numpy()
    np.testing.assert_allclose(cost, cost_cvx, rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("name", list(CASES))
def test_kkt_residuals_feasibility_and_dynamics(name: str) -> None:
    kw_fn, draw = CASES[name]
    ctrl = NativeMPC(**kw_fn())
    x0, ref = draw(200, seed=2)
    x, u = ctrl.solve(x0, ref)
    assert ctrl.last_stats.max_kkt_residual <= 1e-9
    p = ctrl.problem
    assert bool((u >= p.u_min - 1e-10).all() and (u <= p.u_max + 1e-10).all())
    assert bool((x[:, 1:] >= p.x_min - 1e-10).all() and (x[:, 1:] <= p.x_max + 1e-10).all())
    torch.testing.assert_close(x, p.rollout(x0, u, ref), atol=1e-10, rtol=0)
    # KKT recomputed here, independently of the condensation: with g_i(u) ≤ 0 the bounds that are
    # tight at the plan, ∇J(u) + Σ μ_i ∇g_i(u) = 0 must have a solution μ ≥ 0 (NNLS residual ≈ 0)
    from scipy.optimize import nnls

    uu = u.clone().requires_grad_(True)
    J = p.cost(p.rollout(x0, uu, ref), uu, ref).sum()
    (grad,) = torch.autograd.grad(J, uu)
    N, F, m = u.shape
    dx = torch.autograd.functional.jacobian(lambda v: p.rollout(x0[:1], v, ref[:1])[0, 1:], u[:1])  # [F, n, 1, F, m]
    dx = dx.reshape(F * p.n, F * m).numpy()  # linear in u: the same for every row (x0, r enter affinely)
    xs = x[:, 1:].reshape(N, -1).numpy()
    xmin, xmax = p.x_min.repeat(F).numpy(), p.x_max.repeat(F).numpy()
    umin, umax = p.u_min.repeat(F).numpy(), p.u_max.repeat(F).numpy()
    worst = 0.0
    for i in range(N):
        ui = u[i].reshape(-1).numpy()
        cols = [np.eye(F * m)[j] for j in np.flatnonzero(np.abs(ui - umax) < 1e-9)]
        cols += [-np.eye(F * m)[j] for j in np.flatnonzero(np.abs(ui - umin) < 1e-9)]
        cols += [dx[j] for j in np.flatnonzero(np.abs(xs[i] - xmax) < 1e-9)]
        cols += [-dx[j] for j in np.flatnonzero(np.abs(xs[i] - xmin) < 1e-9)]
        gi = grad[i].reshape(-1).numpy()
        if cols:
            _, res = nnls(np.stack(cols, 1), -gi)
        else:
            res = float(np.abs(gi).max())
        worst = max(worst, res / (1 + np.abs(gi).max()))
    assert worst < 1e-8


def test_general_problem_with_output_map_exogenous_input_and_terminal_weight() -> None:
    g = torch.Generator().manual_seed(5)
    n, m, q, F = 3, 2, 2, 8
    d = torch.float64
    kw = dict(
        A=torch.eye(n, dtype=d) + 0.2 * torch.randn(n, n, generator=g, dtype=d),
        B=torch.randn(n, m, generator=g, dtype=d), Q=torch.eye(q), R=0.5 * torch.eye(m), horizon=F,
        u_min=-0.7, u_max=0.6, x_min=[-1.0, -2.0, -INF], x_max=[1.0, 2.0, 1.5],
        C=torch.randn(q, n, generator=g, dtype=d), E=0.3 * torch.randn(n, q, generator=g, dtype=d),
        Qf=3 * torch.eye(q),
    )
    ctrl = NativeMPC(**kw)
    x0 = 0.3 * torch.randn(30, n, generator=g, dtype=d)
    ref = 0.8 * torch.randn(30, F, q, generator=g, dtype=d)
    u_cvx, _, status = CvxpyOracle(kw)(x0, ref)
    ok = torch.tensor([s == "optimal" for s in status])
    assert ok.sum() >= 25
    x, u = ctrl.solve(x0[ok], ref[ok])
    assert ctrl.last_stats.active_share > 0.5
    np.testing.assert_allclose(u.numpy(), u_cvx[ok.numpy()], atol=1e-6, rtol=0)


def test_parallel_bounds_that_coincide() -> None:
    """ARIMA with x0 = 1: x_1 = 1 − u_0 ≤ 1.5 is the same bound as u_0 ≥ −0.5; rows are merged."""
    kw = arima_problem()
    ctrl = NativeMPC(**kw)
    assert ctrl.qp(torch.float64, torch.device("cpu")).num_merged == 1  # two-sided rows: x_1 into u_0
    x0 = torch.ones(20, 1, dtype=torch.float64)
    ref = torch.linspace(2.2, 3.0, 20, dtype=torch.float64)[:, None, None].expand(20, 25, 1).clone()
    x, u = ctrl.solve(x0, ref)
    assert bool(((x[:, 1] - 1.5).abs() < 1e-12).all())  # both bounds hold with equality
    u_cvx, _, _ = CvxpyOracle(kw)(x0, ref)
    np.testing.assert_allclose(u.numpy(), u_cvx, atol=1e-6, rtol=0)
    # at the coincidence the map has a kink in x0; the gradient is the one-sided derivative that
    # keeps the control bound (x0 decreasing: x_1 < 1.5 and u_0 = −0.5 stays)
    x0r = x0[:4].clone().requires_grad_(True)
    _, ur = ctrl.solve(x0r, ref[:4])
    (grad,) = torch.autograd.grad(ur[:, 0].sum(), x0r)
    eps = 1e-6
    u0 = lambda a: ctrl.solve(a, ref[:4])[1][:, 0, 0]  # noqa: E731
    one_sided = (u0(x0[:4]) - u0(x0[:4] - eps)) / eps
    other_side = (u0(x0[:4] + eps) - u0(x0[:4])) / eps
    torch.testing.assert_close(grad[:, 0], one_sided, atol=1e-6, rtol=0)
    torch.testing.assert_close(one_sided, torch.zeros(4, dtype=torch.float64), atol=1e-6, rtol=0)
    torch.testing.assert_close(other_side, torch.ones(4, dtype=torch.float64), atol=1e-6, rtol=0)  # a kink


def test_unconstrained_matches_lq_tracking() -> None:
    kw = {k: v for k, v in lane_change_problem().items() if k not in ("u_min", "u_max", "x_min", "x_max")}
    x0, ref = lane_change_draw(16, seed=3)
    _, u = NativeMPC(**kw).solve(x0, ref)
    _, u_lq = make("controller", "lq_tracking", **kw).solve(x0, ref)
    torch.testing.assert_close(u, u_lq, atol=1e-10, rtol=0)


# -- dtypes, warm start, fallback -------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CASES))
def test_float32(name: str) -> None:
    kw_fn, draw = CASES[name]
    x0, ref = draw(50, seed=4)
    _, u64 = NativeMPC(**kw_fn()).solve(x0, ref)
    x, u = NativeMPC(**kw_fn()).solve(x0.float(), ref.float())
    assert x.dtype == u.dtype == torch.float32
    assert float((u.double() - u64).abs().max()) < 1e-5  # computed in float64 by default
    ctrl = NativeMPC(**kw_fn(), compute_dtype="input")  # all in float32
    x, u = ctrl.solve(x0.float(), ref.float())
    assert u.dtype == torch.float32 and ctrl.last_stats.max_kkt_residual <= 1e-4
    # float32 KKT residuals of 1e-4 relative to the bounds' scale (lane change: positions ~60 m)
    assert float((u.double() - u64).abs().max()) < 5e-2
    x0r = x0.float().requires_grad_(True)
    x, u = ctrl.solve(x0r, ref.float())
    (g,) = torch.autograd.grad(u.sum() + x.sum(), x0r)
    assert g.dtype == torch.float32 and bool(torch.isfinite(g).all())


@pytest.mark.parametrize("name", list(CASES))
def test_warm_start_gives_the_same_answer(name: str) -> None:
    kw_fn, draw = CASES[name]
    x0, ref = draw(100, seed=6)
    cold = NativeMPC(**kw_fn(), warm_start=False)
    warm = NativeMPC(**kw_fn())
    warm.solve(x0, ref)
    assert not warm.last_stats.warm_started
    # a nearby problem (as in training, one step later) and an unrelated one
    for x0b, refb in ((x0, ref + 0.05 * torch.randn_like(ref)), draw(100, seed=7)):
        _, u_warm = warm.solve(x0b, refb)
        assert warm.last_stats.warm_started
        _, u_cold = cold.solve(x0b, refb)
        torch.testing.assert_close(u_warm, u_cold, atol=1e-10, rtol=0)
    assert warm.last_stats.max_kkt_residual <= 1e-9
    # a different batch size starts cold the first time ...
    warm.solve(x0[:10], ref[:10])
    assert not warm.last_stats.warm_started
    # ... and each size then keeps its own warm start while the sizes alternate (an inner
    # maximisation on the attacked rows, then the whole batch), still with the cold answer
    for x0b, refb in ((x0, ref + 0.02), (x0[:10], ref[:10] + 0.02), (x0, ref - 0.02)):
        _, u_warm = warm.solve(x0b, refb)
        assert warm.last_stats.warm_started
        _, u_cold = cold.solve(x0b, refb)
        torch.testing.assert_close(u_warm, u_cold, atol=1e-10, rtol=0)
    warm.reset_warm_start()
    warm.solve(x0[:10], ref[:10])
    assert not warm.last_stats.warm_started


def test_only_the_last_few_batch_sizes_keep_a_warm_start() -> None:
    kw_fn, draw = CASES["lane_change"]
    x0, ref = draw(40, seed=9)
    warm = NativeMPC(**kw_fn())
    sizes = list(range(40, 40 - 2 * (NativeMPC.WARM_SIZES + 2), -2))  # more sizes than are kept
    for n in sizes:
        warm.solve(x0[:n], ref[:n])
    warm.solve(x0[:sizes[-2]], ref[:sizes[-2]])  # recent: kept
    assert warm.last_stats.warm_started
    warm.solve(x0[:sizes[0]], ref[:sizes[0]])  # the oldest: dropped
    assert not warm.last_stats.warm_started


def test_fallback_rows_still_exact() -> None:
    kw = lane_change_problem()
    x0, ref = lane_change_draw(60, seed=8)
    _, u_ref = NativeMPC(**kw).solve(x0, ref)
    ctrl = NativeMPC(**kw, admm_iters=0, max_active_set_iters=2, fallback_admm_iters=300)  # rows fall back
    _, u = ctrl.solve(x0, ref)
    assert ctrl.last_stats.retried_rows > 0 and ctrl.last_stats.fallback_rows == 0
    torch.testing.assert_close(u, u_ref, atol=1e-9, rtol=0)


# -- gradients ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CASES))
def test_check_gradients(name: str) -> None:
    kw_fn, draw = CASES[name]
    ctrl = NativeMPC(**kw_fn())
    x0, ref = draw(8, seed=9)
    result = check_gradients(ctrl, x0, ref, eps=1e-6, tol=1e-6)
    assert result.passed, str(result)


def test_check_gradients_catches_the_unconstrained_gradient() -> None:
    """The check above can fail: the exact plan with the closed form's (wrong) gradient."""
    kw = lane_change_problem()
    native = NativeMPC(**kw)
    lq = make("controller", "lq_tracking", **{k: v for k, v in kw.items() if k not in ("u_min", "u_max", "x_min", "x_max")})

    def straight_through(x0: torch.Tensor, ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x, u = native.solve(x0, ref)
        x_lq, u_lq = lq.solve(x0, ref)
        return x.detach() + (x_lq - x_lq.detach()), u.detach() + (u_lq - u_lq.detach())

    x0, ref = lane_change_draw(6, seed=9)
    result = check_gradients(straight_through, x0, ref, eps=1e-6, tol=1e-6)
    assert not result.passed


def _hvp_and_difference(ctrl, x0: torch.Tensor, truth: torch.Tensor, *, seed: int, width: int, reduce
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """The Hessian-vector product in θ of ``reduce(J^C(π(x0, f_θ(h)); x0, s))`` by double backward,
    and its central difference of gradients, for a small nonlinear forecaster
    f_θ(h) = s + tanh(h θ) (a nonlinearity, so that the cost has curvature beyond the MPC's own)."""
    N, F, q = truth.shape
    g = torch.Generator().manual_seed(seed)
    hist = torch.randn(N, width, generator=g, dtype=torch.float64)
    W0 = 0.05 * torch.randn(width, F * q, generator=g, dtype=torch.float64)

    def grad(W: torch.Tensor, create_graph: bool) -> torch.Tensor:
        W = W if create_graph else W.detach().requires_grad_(True)
        _, u = ctrl.solve(x0, truth + torch.tanh(hist @ W).reshape(N, F, q))
        return torch.autograd.grad(reduce(ctrl.control_cost(u, x0, truth)), W, create_graph=create_graph)[0]

    W = W0.clone().requires_grad_(True)
    v = torch.randn(W0.shape, generator=g, dtype=torch.float64)
    (hvp,) = torch.autograd.grad((grad(W, True) * v).sum(), W)
    eps = 1e-6
    return hvp, (grad(W0 + eps * v, False) - grad(W0 - eps * v, False)) / (2 * eps)


@pytest.mark.parametrize("name", list(CASES))
def test_hessian_vector_product_of_the_control_cost(name: str) -> None:
    """HVP of J^C(π(x0, f_θ(h)); x0, s) in θ (double backward) vs a difference of gradients."""
    kw_fn, draw = CASES[name]
    ctrl = NativeMPC(**kw_fn())
    x0, truth = draw(12, seed=10)
    hvp, fd = _hvp_and_difference(ctrl, x0, truth, seed=11, width=6, reduce=torch.mean)
    assert float(hvp.abs().max()) > 1e-3
    assert float((hvp - fd).abs().max()) <= 1e-6 * (1 + float(fd.abs().max()))
    assert ctrl.last_stats.active_share > 0.5  # the bounds are active where the HVP is taken


def test_double_backward_of_the_solution_map_is_zero_on_a_fixed_active_set() -> None:
    """With the active set fixed the solution is affine in (x0, reference): ∂²u/∂x0² = 0."""
    ctrl = NativeMPC(**arima_problem())
    x0, ref = arima_draw(6, seed=12)
    x0r = x0.clone().requires_grad_(True)
    _, u = ctrl.solve(x0r, ref)
    (g,) = torch.autograd.grad((u**2).sum(), x0r, create_graph=True)
    (h,) = torch.autograd.grad(g.sum(), x0r)
    # d²(Σu²)/dx0² = 2 Σ (du/dx0)²  (row-wise), since d²u/dx0² = 0
    jac = torch.autograd.functional.jacobian(lambda a: ctrl.solve(a, ref)[1].sum(0), x0)  # [F, 1, N, 1]
    expected = 2 * (jac[:, 0, :, 0] ** 2).sum(0)
    torch.testing.assert_close(h[:, 0], expected, atol=1e-10, rtol=1e-8)


# -- soft state bounds -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CASES))
def test_soft_state_bounds_match_cvxpy_and_the_hard_problem(name: str) -> None:
    kw_fn, draw = CASES[name]
    kw = kw_fn()
    x0, ref = draw(25, seed=14)
    _, u_hard = NativeMPC(**kw).solve(x0, ref)
    _, u_big = NativeMPC(**kw, soft_state_bounds=True).solve(x0, ref)  # penalty 1e4: exact
    torch.testing.assert_close(u_big, u_hard, atol=1e-9, rtol=0)
    ctrl = NativeMPC(**kw, soft_state_bounds=True, state_penalty=1.0)  # small: bounds are traded
    x, u = ctrl.solve(x0, ref)
    p = ctrl.problem
    beyond = ((x[:, 1:] > p.x_max + 1e-6) | (x[:, 1:] < p.x_min - 1e-6)).flatten(1).any(1)
    assert beyond.double().mean() >= 0.1  # rows where a state bound is given up (saturated rows)
    u_cvx, _, status = CvxpyOracle(kw, soft_penalty=1.0)(x0, ref)
    assert all(s_ == "optimal" for s_ in status)
    np.testing.assert_allclose(u.numpy(), u_cvx, atol=1e-6, rtol=0)
    assert ctrl.last_stats.max_kkt_residual <= 1e-9
    result = check_gradients(ctrl, x0[beyond][:5], ref[beyond][:5], eps=1e-6, tol=1e-6)
    assert result.passed, str(result)


def test_soft_state_bounds_accept_x0_outside_the_box() -> None:
    kw = arima_problem()
    x0 = torch.tensor([[2.0], [-3.0], [0.5]], dtype=torch.float64)
    ref = torch.zeros(3, 25, 1, dtype=torch.float64)
    with pytest.raises(InvalidInputError, match="outside the state box"):
        NativeMPC(**kw).solve(x0, ref)
    _, u = NativeMPC(**kw, soft_state_bounds=True, state_penalty=5.0).solve(x0, ref)
    u_cvx, _, _ = CvxpyOracle(kw, soft_penalty=5.0)(x0, ref)
    np.testing.assert_allclose(u.numpy(), u_cvx, atol=1e-6, rtol=0)


# -- devices ---------------------------------------------------------------------------------------------
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("name", list(CASES))
def test_cuda_matches_cpu(name: str) -> None:
    kw_fn, draw = CASES[name]
    x0, ref = draw(64, seed=15)
    _, u_cpu = NativeMPC(**kw_fn()).solve(x0, ref)
    ctrl = NativeMPC(**kw_fn())
    x0c = x0.cuda().requires_grad_(True)
    x, u = ctrl.solve(x0c, ref.cuda())
    assert u.device.type == "cuda"
    torch.testing.assert_close(u.cpu(), u_cpu, atol=1e-9, rtol=0)
    (g,) = torch.autograd.grad(u.sum() + x.sum(), x0c)
    x0r = x0.clone().requires_grad_(True)
    xr, ur = NativeMPC(**kw_fn()).solve(x0r, ref)
    (gr,) = torch.autograd.grad(ur.sum() + xr.sum(), x0r)
    torch.testing.assert_close(g.cpu(), gr, atol=1e-8, rtol=0)
    _, u32 = NativeMPC(**kw_fn(), compute_dtype="input").solve(x0.float().cuda(), ref.float().cuda())
    assert u32.dtype == torch.float32 and float((u32.double().cpu() - u_cpu).abs().max()) < 5e-2


# -- contract details ---------------------------------------------------------------------------------
def test_registered_and_tensordict_form() -> None:
    assert "mpc_native" in available("controller")
    kw = arima_problem()
    x0, ref = arima_draw(5, seed=13)
    ctrl = make("controller", "mpc_native", **kw, in_keys=["start", "ref"], out_keys=["xs", "us"])
    out = ctrl(TensorDict({"start": x0, "ref": ref}, batch_size=[5]))
    x, u = ctrl.solve(x0, ref)
    torch.testing.assert_close(out["us"], u)
    torch.testing.assert_close(out["xs"], x)
    td = make("controller", "mpc_native", **kw)(TensorDict({keys.X0: x0, keys.FORECAST: ref}, batch_size=[5]))
    torch.testing.assert_close(td.get(keys.PLAN_U), u)


@pytest.mark.parametrize("when", ["first_step", "later_step"])
def test_infeasible_rows_are_named(when: str) -> None:
    """x_{t+1} = x_t − u_t + r_{t+1}, |u| ≤ 0.1, |x| ≤ 0.5: a push r = 1 cannot be cancelled."""
    kw = dict(A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], E=[[1.0]], horizon=5, u_min=-0.1, u_max=0.1,
              x_min=-0.5, x_max=0.5)
    x0 = torch.zeros(5, 1, dtype=torch.float64)
    ref = torch.zeros(5, 5, 1, dtype=torch.float64)
    t = 0 if when == "first_step" else 2  # x_1 (a bound parallel to u_0's) or x_3 (a general row)
    ref[[1, 3], t] = 1.0
    with pytest.raises(InfeasibleProblemError, match=r"row\(s\) 1, 3\b"):
        NativeMPC(**kw).solve(x0, ref)
    x, u = NativeMPC(**kw).solve(x0[[0, 2, 4]], ref[[0, 2, 4]])  # the other rows are fine
    assert bool((x.abs() <= 0.5 + 1e-12).all())


def test_empty_batch_and_rows_without_active_bounds() -> None:
    ctrl = NativeMPC(**arima_problem())
    x, u = ctrl.solve(torch.zeros(0, 1, dtype=torch.float64), torch.zeros(0, 25, 1, dtype=torch.float64))
    assert x.shape == (0, 26, 1) and u.shape == (0, 25, 1)
    # reference = x0 inside the box: nothing binds, the plan is u = 0 and du/dx0 is the closed form's
    x0 = torch.full((3, 1), 0.2, dtype=torch.float64, requires_grad=True)
    ref = torch.full((3, 25, 1), 0.2, dtype=torch.float64)
    _, u = ctrl.solve(x0, ref)
    assert ctrl.last_stats.active_share == 0.0 and float(u.detach().abs().max()) < 1e-12
    (g,) = torch.autograd.grad(u.sum(), x0)
    lq = {k: v for k, v in arima_problem().items() if k not in ("u_min", "u_max", "x_min", "x_max")}
    x0b = x0.detach().clone().requires_grad_(True)
    (g_lq,) = torch.autograd.grad(make("controller", "lq_tracking", **lq).solve(x0b, ref)[1].sum(), x0b)
    torch.testing.assert_close(g, g_lq, atol=1e-12, rtol=0)


def test_bad_options() -> None:
    with pytest.raises(InvalidInputError, match="compute_dtype"):
        NativeMPC(**arima_problem(), compute_dtype="half")
    with pytest.raises(InvalidInputError, match="max_active_set_iters"):
        NativeMPC(**arima_problem(), max_active_set_iters=0)
    with pytest.raises(InvalidInputError, match="kkt_tol"):
        NativeMPC(**arima_problem(), kkt_tol=-1.0)
    with pytest.raises(InvalidInputError, match="state_penalty"):
        NativeMPC(**arima_problem(), soft_state_bounds=True, state_penalty=0.0)


@pytest.mark.parametrize("name", list(CASES))
def test_warm_started_calls_keep_an_earlier_calls_gradient(name: str) -> None:
    """A warm start reuses the previous call's factors; a second call whose active sets change must
    not alter the first call's (still taped) gradient, which must equal a cold controller's."""
    kw_fn, draw = CASES[name]
    x0, ref = draw(40, seed=21)
    g = torch.Generator().manual_seed(22)
    ctrl = NativeMPC(**kw_fn())
    ctrl.solve(x0, ref)  # the warm start of the next two calls
    r1 = (ref + 1e-3 * torch.randn(ref.shape, generator=g, dtype=ref.dtype)).requires_grad_(True)
    _, u1 = ctrl.solve(x0, r1)
    w = torch.randn(u1.shape, generator=g, dtype=u1.dtype)
    r2 = (ref + 0.1 * torch.randn(ref.shape, generator=g, dtype=ref.dtype)).requires_grad_(True)
    _, u2 = ctrl.solve(x0, r2)  # active sets change: the search refactors some rows
    assert ctrl.last_stats.pdas_iterations > 1
    (g1,) = torch.autograd.grad((u1 * w).sum(), r1)
    cold = NativeMPC(**kw_fn(), warm_start=False)
    rc = r1.detach().clone().requires_grad_(True)
    _, uc = cold.solve(x0, rc)
    (gc,) = torch.autograd.grad((uc * w).sum(), rc)
    torch.testing.assert_close(u1.detach(), uc.detach(), atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(g1, gc, atol=1e-9, rtol=1e-9)
    assert float(gc.abs().max()) > 1e-3


def test_a_warm_start_after_a_call_that_searched_no_row() -> None:
    """The first call's plans all meet the bounds (nothing searched); the next call, warm-started
    from those empty active sets, has bounds that bind: its plan must equal a cold controller's."""
    kw = arima_problem()
    x0, ref = arima_draw(30, seed=23)
    ctrl = NativeMPC(**kw)
    ctrl.solve(x0, x0[:, None, :].expand_as(ref).clone())  # track x0 itself: u = 0, no bound binds
    assert ctrl.last_stats.searched_rows == 0
    _, u = ctrl.solve(x0, ref)
    assert ctrl.last_stats.warm_started and ctrl.last_stats.searched_rows > 0
    _, u_cold = NativeMPC(**kw, warm_start=False).solve(x0, ref)
    torch.testing.assert_close(u, u_cold, atol=1e-9, rtol=1e-9)


# -- robot scale: k decoupled double integrators (n = 12) --------------------------------------------
# Small horizons keep the cvxpy oracle and the finite differences fast; with |u| ≤ 1 and x0 ~ 3·N(0, 1)
# some rows hold more active than free controls (they factor H on their free controls) and others
# fewer (they factor the dual block), so both kinds of factor and their mixed batches are checked.
ROBOT_F = 12


def _robot(state_bounds: bool, N: int, seed: int) -> tuple[dict[str, Any], torch.Tensor, torch.Tensor]:
    from benchmark_problems import robot_draw, robot_problem

    kw = robot_problem(6, ROBOT_F, state_bounds)
    x0, ref = robot_draw(N, seed, 6, ROBOT_F, state_bounds)
    return kw, x0, ref


@pytest.mark.parametrize("state_bounds", [False, True], ids=["input bounds", "state bounds"])
def test_robot_scale_agrees_with_cvxpy(state_bounds: bool) -> None:
    kw, x0, ref = _robot(state_bounds, 10, seed=31)
    ctrl = NativeMPC(**kw)
    x, u = ctrl.solve(x0, ref)
    u_cvx, cost_cvx, status = CvxpyOracle(kw)(x0, ref)
    assert all(s == "optimal" for s in status)
    assert active_share(ctrl, x, u) == 1.0
    held = ((u.abs() - 1).abs() < 1e-9).flatten(1).sum(1)
    nz = ROBOT_F * 6
    if not state_bounds:  # both kinds of factor are used in this batch
        assert bool((held > nz - held).any()) and bool((held < nz - held).any())
    else:
        vel = x[:, 1:, 6:]
        assert bool(((vel.abs() - 2).abs() < 1e-9).any()), "a state bound should bind somewhere"
    np.testing.assert_allclose(u.numpy(), u_cvx, atol=1e-6, rtol=0)
    cost = ctrl.problem.cost(x, u, ref).numpy()
    # never worse than the tight cvxpy solve by more than 1e-6 relative (and equal to it to rounding)
    assert np.all(cost <= cost_cvx * (1 + 1e-6))
    np.testing.assert_allclose(cost, cost_cvx, rtol=1e-8)
    assert ctrl.last_stats.max_kkt_residual <= 1e-9


@pytest.mark.parametrize("state_bounds", [False, True], ids=["input bounds", "state bounds"])
def test_robot_scale_gradients_and_warm_starts(state_bounds: bool) -> None:
    """Finite differences of the solution map, and warm-started calls whose references move (sets
    change in some rows, whose factors are patched) give a cold controller's plans and gradients,
    also for an earlier call whose backward runs after a later call patched its factors."""
    kw, x0, ref = _robot(state_bounds, 6, seed=32)
    ctrl = NativeMPC(**kw)
    result = check_gradients(ctrl, x0, ref, eps=1e-6, tol=1e-6)
    assert result.passed, str(result)
    cold = NativeMPC(**kw, warm_start=False)
    g = torch.Generator().manual_seed(33)
    w = torch.randn(x0.shape[0], ROBOT_F, 6, generator=g, dtype=torch.float64)
    ctrl.solve(x0, ref)
    pending = []
    changed = 0
    for step in range(4):
        r = (ref + 0.05 * (step + 1) * torch.randn(ref.shape, generator=g, dtype=ref.dtype)).requires_grad_(True)
        _, u = ctrl.solve(x0, r)
        assert ctrl.last_stats.warm_started
        changed += ctrl.last_stats.pdas_iterations > 1
        pending.append((r, u))
    assert changed, "the references should move enough to change some active sets"
    for r, u in reversed(pending):  # backward passes after later calls patched the factors
        (gw,) = torch.autograd.grad((u * w).sum(), r)
        rc = r.detach().clone().requires_grad_(True)
        _, uc = cold.solve(x0, rc)
        (gc,) = torch.autograd.grad((uc * w).sum(), rc)
        torch.testing.assert_close(u.detach(), uc.detach(), atol=1e-9, rtol=1e-9)
        torch.testing.assert_close(gw, gc, atol=1e-9, rtol=1e-9)


def test_robot_scale_hessian_vector_product() -> None:
    """Double backward through rows of both factor kinds: an HVP in a forecaster's weights against a
    central difference of gradients."""
    kw, x0, truth = _robot(False, 6, seed=34)
    ctrl = NativeMPC(**kw)
    hvp, fd = _hvp_and_difference(ctrl, x0, truth, seed=35, width=5, reduce=torch.sum)
    torch.testing.assert_close(hvp, fd, atol=1e-5 * float(fd.abs().max()), rtol=1e-5)


def test_an_absurd_horizon_is_refused_before_anything_is_allocated() -> None:
    from benchmark_problems import robot_problem

    # beyond the machine's memory, the problem itself refuses it (MPCProblem's size check) ...
    with pytest.raises(InvalidInputError, match=r"horizon F = 2000 is too long|GiB for horizon F = 2000, n = 12, m = 6"):
        NativeMPC(**robot_problem(6, 2000))

    # ... and beyond the solver's own limit, mpc_native does, before allocating its dense form
    class Capped(NativeMPC):
        MAX_DENSE_BYTES = 2**20

    with pytest.raises(InvalidInputError, match=r"GiB for horizon F = 40, n = 12, m = 6"):
        Capped(**robot_problem(6, 40))
    # the estimate covers what the solver then holds (float64), within a small factor
    for kw in (robot_problem(6, 20), robot_problem(6, 20, True), lane_change_problem(), arima_problem()):
        ctrl = NativeMPC(**kw)
        qp = ctrl.qp(torch.float64, torch.device("cpu"))
        held = sum(v.numel() * v.element_size() for v in vars(qp).values() if isinstance(v, torch.Tensor))
        assert held <= ctrl.dense_bytes() <= 2 * held


def test_a_retained_graph_keeps_its_factors_when_later_calls_patch_them() -> None:
    """A backward with retain_graph=True, then a warm call whose active sets change (its factors
    are patched), then the same backward again: both equal a cold controller's gradient."""
    kw, x0, ref = _robot(False, 6, seed=36)
    ctrl, cold = NativeMPC(**kw), NativeMPC(**kw, warm_start=False)
    g = torch.Generator().manual_seed(37)
    w = torch.randn(x0.shape[0], ROBOT_F, 6, generator=g, dtype=torch.float64)
    ctrl.solve(x0, ref)
    r1 = (ref + 1e-3 * torch.randn(ref.shape, generator=g, dtype=ref.dtype)).requires_grad_(True)
    _, u1 = ctrl.solve(x0, r1)
    loss = (u1 * w).sum()
    (first,) = torch.autograd.grad(loss, r1, retain_graph=True)
    ctrl.solve(x0, ref + 0.2 * torch.randn(ref.shape, generator=g, dtype=ref.dtype))
    assert ctrl.last_stats.pdas_iterations > 1  # sets changed: factors were patched
    (again,) = torch.autograd.grad(loss, r1)
    rc = r1.detach().clone().requires_grad_(True)
    _, uc = cold.solve(x0, rc)
    (gc,) = torch.autograd.grad((uc * w).sum(), rc)
    torch.testing.assert_close(first, gc, atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(again, gc, atol=1e-9, rtol=1e-9)
