"""Each solver's update rule against an independent computation (torch.optim, closed forms)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from robustgame import make
from robustgame.errors import InvalidInputError, SolverFailedError


def _game(seed: int = 0, nf: int = 5, na: int = 4):
    """A smooth non-quadratic game 𝒥(x, y) on two vectors (float64)."""
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(nf, nf, generator=g, dtype=torch.float64)
    A = A @ A.T / nf + torch.eye(nf, dtype=torch.float64)
    B = torch.randn(nf, na, generator=g, dtype=torch.float64)
    C = torch.randn(na, na, generator=g, dtype=torch.float64)
    C = C @ C.T / na + torch.eye(na, dtype=torch.float64)
    x0 = torch.randn(nf, generator=g, dtype=torch.float64)
    y0 = torch.randn(na, generator=g, dtype=torch.float64)

    def f(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return 0.5 * x @ A @ x + torch.tanh(x) @ B @ y - 0.5 * y @ C @ y + 0.1 * (x**4).sum()

    return f, x0, y0, (A, B, C)


@pytest.mark.parametrize("player", ["min", "max"])
def test_alternating_adam_matches_torch_adam(player: str) -> None:
    """With the other player frozen (lr 0), each player's trajectory is torch.optim.Adam's
    (maximize=True for the maximiser)."""
    f, x0, y0, _ = _game()
    x, y = torch.nn.Parameter(x0.clone()), torch.nn.Parameter(y0.clone())
    lr_min, lr_max = (0.05, 0.0) if player == "min" else (0.0, 0.05)
    solver = make("solver", "alternating_adam", min_params=[x], max_params=[y], lr_min=lr_min, lr_max=lr_max,
                  betas=(0.8, 0.99), eps=1e-6)
    xr, yr = torch.nn.Parameter(x0.clone()), torch.nn.Parameter(y0.clone())
    moving = xr if player == "min" else yr
    opt = torch.optim.Adam([moving], lr=0.05, betas=(0.8, 0.99), eps=1e-6, maximize=player == "max")
    for _ in range(25):
        solver.step(lambda: f(x, y))
        opt.zero_grad()
        f(xr, yr).backward()
        opt.step()
    torch.testing.assert_close(x.detach(), xr.detach(), rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(y.detach(), yr.detach(), rtol=1e-10, atol=1e-12)
    assert x.grad is None and y.grad is None  # the solver never writes .grad


def test_alternating_takes_the_maximiser_gradient_after_the_minimiser_moved() -> None:
    f, x0, y0, _ = _game()
    x, y = torch.nn.Parameter(x0.clone()), torch.nn.Parameter(y0.clone())
    solver = make("solver", "alternating_adam", min_params=[x], max_params=[y], lr_min=0.1, lr_max=0.1)
    log = solver.step(lambda: f(x, y))
    x1 = x0 - 0.1 * torch.sign(torch.autograd.functional.jacobian(lambda v: f(v, y0), x0))  # Adam's first step
    torch.testing.assert_close(x.detach(), x1, rtol=1e-6, atol=1e-6)
    gy = torch.autograd.functional.jacobian(lambda v: f(x1, v), y0)
    torch.testing.assert_close(y.detach(), y0 + 0.1 * torch.sign(gy), rtol=1e-6, atol=1e-6)
    assert log["game_cost"] == pytest.approx(f(x0, y0).item())
    assert log["game_cost_after_min"] == pytest.approx(f(x1, y0).item(), rel=1e-6)
    assert log["grad_norm_max"] == pytest.approx(gy.norm().item(), rel=1e-6)


@pytest.mark.parametrize("optimizer", ["sgd", "momentum", "adam"])
def test_simultaneous_gda_matches_torch_optimizers(optimizer: str) -> None:
    f, x0, y0, _ = _game()
    x, y = torch.nn.Parameter(x0.clone()), torch.nn.Parameter(y0.clone())
    solver = make("solver", "simultaneous_gda", min_params=[x], max_params=[y], lr_min=0.03, lr_max=0.02,
                  optimizer=optimizer, momentum=0.7)
    xr, yr = torch.nn.Parameter(x0.clone()), torch.nn.Parameter(y0.clone())
    if optimizer == "adam":
        ox, oy = torch.optim.Adam([xr], lr=0.03), torch.optim.Adam([yr], lr=0.02, maximize=True)
    else:
        mom = 0.7 if optimizer == "momentum" else 0.0
        ox, oy = torch.optim.SGD([xr], lr=0.03, momentum=mom), torch.optim.SGD([yr], lr=0.02, momentum=mom,
                                                                               maximize=True)
    for _ in range(20):
        solver.step(lambda: f(x, y))
        ox.zero_grad()
        oy.zero_grad()
        f(xr, yr).backward()  # both gradients at the same point
        ox.step()
        oy.step()
    torch.testing.assert_close(x.detach(), xr.detach(), rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(y.detach(), yr.detach(), rtol=1e-10, atol=1e-12)


def test_follow_the_ridge_step_is_the_closed_form() -> None:
    """One step equals x − η_x ∇x f and y + η_y ∇y f + η_x (∇²yy f)⁻¹ ∇²yx f ∇x f, with the
    Hessian blocks from torch.autograd.functional.hessian and an explicit solve."""
    f, x0, y0, _ = _game()
    x, y = torch.nn.Parameter(x0.clone()), torch.nn.Parameter(y0.clone())
    solver = make("solver", "follow_the_ridge", min_params=[x], max_params=[y], lr_min=0.05, lr_max=0.03,
                  damping=0.0, cg_tol=1e-13, cg_max_iter=50)
    log = solver.step(lambda: f(x, y))
    gx, gy = torch.autograd.functional.jacobian(f, (x0, y0))
    (_, _), (Hyx, Hyy) = torch.autograd.functional.hessian(f, (x0, y0))
    expected_y = y0 + 0.03 * gy + 0.05 * torch.linalg.solve(Hyy, Hyx @ gx)
    torch.testing.assert_close(x.detach(), x0 - 0.05 * gx, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(y.detach(), expected_y, rtol=1e-9, atol=1e-10)
    assert log["cg_residual"] < 1e-12 and log["cg_iterations"] <= 4  # 4 unknowns: CG is exact in ≤ 4 steps
    # the last CG solution is kept as the warm start of the next step
    torch.testing.assert_close(solver.state["cg_solution", "0"], expected_y - (y0 + 0.03 * gy), rtol=1e-9, atol=1e-10)


def test_follow_the_ridge_damping_is_a_shifted_solve() -> None:
    f, x0, y0, _ = _game()
    x, y = torch.nn.Parameter(x0.clone()), torch.nn.Parameter(y0.clone())
    solver = make("solver", "follow_the_ridge", min_params=[x], max_params=[y], lr_min=0.05, lr_max=0.03,
                  damping=0.5, cg_tol=1e-13, cg_max_iter=50)
    solver.step(lambda: f(x, y))
    gx, gy = torch.autograd.functional.jacobian(f, (x0, y0))
    (_, _), (Hyx, Hyy) = torch.autograd.functional.hessian(f, (x0, y0))
    shifted = -Hyy + 0.5 * torch.eye(4, dtype=torch.float64)
    expected_y = y0 + 0.03 * gy + torch.linalg.solve(shifted, Hyx @ (-0.05 * gx))
    torch.testing.assert_close(y.detach(), expected_y, rtol=1e-9, atol=1e-10)


def test_parameter_forms_give_the_same_trajectory() -> None:
    """A list of tensors, a module and TensorDict.from_module (with a buffer, skipped) agree."""
    torch.manual_seed(0)
    fm = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4)).double()
    am = torch.nn.Linear(3, 3).double()
    h = torch.randn(8, 3, dtype=torch.float64)
    init_f = {k: v.clone() for k, v in fm.state_dict().items()}
    init_a = {k: v.clone() for k, v in am.state_dict().items()}

    def closure() -> torch.Tensor:
        d = am(h)
        return (fm(h + d) ** 2).mean() - 0.3 * (d**2).mean()

    results = []
    for form in ("list", "module", "tensordict"):
        fm.load_state_dict(init_f)
        am.load_state_dict(init_a)
        fm.eval()
        args = {"list": (list(fm.parameters()), list(am.parameters())), "module": (fm, am),
                "tensordict": (TensorDict.from_module(fm), TensorDict.from_module(am))}[form]
        solver = make("solver", "alternating_adam", min_params=args[0], max_params=args[1], lr_min=0.01, lr_max=0.01)
        for _ in range(5):
            solver.step(closure)
        results.append([p.detach().clone() for p in list(fm.parameters()) + list(am.parameters())])
    for other in results[1:]:
        assert all(torch.equal(p, q) for p, q in zip(results[0], other))


def test_errors_name_the_problem() -> None:
    x = torch.nn.Parameter(torch.zeros(2))
    y = torch.nn.Parameter(torch.zeros(2))
    with pytest.raises(InvalidInputError, match="both"):
        make("solver", "simultaneous_gda", min_params=[x], max_params=[x, y], lr_min=0.1, lr_max=0.1)
    with pytest.raises(InvalidInputError, match="lr_min"):
        make("solver", "simultaneous_gda", min_params=[x], max_params=[y], lr_min=-1.0, lr_max=0.1)
    with pytest.raises(InvalidInputError, match="requires_grad"):
        make("solver", "simultaneous_gda", min_params=[torch.zeros(2)], max_params=[y], lr_min=0.1, lr_max=0.1)
    with pytest.raises(InvalidInputError, match="optimizer"):
        make("solver", "simultaneous_gda", min_params=[x], max_params=[y], lr_min=0.1, lr_max=0.1, optimizer="lbfgs")
    s = make("solver", "simultaneous_gda", min_params=[x], max_params=[y], lr_min=0.1, lr_max=0.1)
    with pytest.raises(SolverFailedError, match="nan"):
        s.step(lambda: (x * y).sum() * float("nan"))
    with pytest.raises(InvalidInputError, match="scalar"):
        s.step(lambda: x * y)
    ftr = make("solver", "follow_the_ridge", min_params=[x], max_params=[y], lr_min=0.1, lr_max=0.1)
    with pytest.raises(SolverFailedError, match="linear in max_params"):
        ftr.step(lambda: (x**2).sum() + y.sum())  # ∇²yy = 0: no ridge


def test_follow_the_ridge_off_the_ridge_drops_or_truncates_the_correction() -> None:
    """With ∇²yy = diag(−2, +1) the maximiser is not at a local maximum and the ridge is not
    defined: CG meets negative curvature. "drop" then takes the plain simultaneous step;
    "truncate" keeps CG's first iterate (the Cauchy point along b)."""
    def f(x, y):
        return (x**2 - y[0] ** 2 + 0.5 * y[1] ** 2 + 3 * x * y[0] + 0.5 * x * y[1]).sum()

    def one_step(name: str, **opts):
        x = torch.nn.Parameter(torch.tensor([1.0], dtype=torch.float64))
        y = torch.nn.Parameter(torch.tensor([0.2, -0.1], dtype=torch.float64))
        log = make("solver", name, min_params=[x], max_params=[y], lr_min=0.1, lr_max=0.1, **opts).step(lambda: f(x, y))
        return y.detach().clone(), log

    y_gda, _ = one_step("simultaneous_gda")
    y_drop, log = one_step("follow_the_ridge", damping=0.0)
    assert log["cg_negative_curvature"] == 1.0 and log["correction_dropped"] == 1.0
    torch.testing.assert_close(y_drop, y_gda)
    y_trunc, log = one_step("follow_the_ridge", damping=0.0, on_negative_curvature="truncate")
    assert log["correction_dropped"] == 0.0
    # first CG iterate: z = (bᵀb / bᵀMb) b with M = −∇²yy = diag(2, −1), b = ∇²yx Δx
    gx = 2 * 1.0 + 3 * 0.2 + 0.5 * -0.1
    b = torch.tensor([3.0, 0.5], dtype=torch.float64) * (-0.1 * gx)
    M = torch.diag(torch.tensor([2.0, -1.0], dtype=torch.float64))
    z = (b @ b) / (b @ M @ b) * b
    torch.testing.assert_close(y_trunc, y_gda + z)
