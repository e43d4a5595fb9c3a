"""Solvers and the equilibrium check on two-player games with known answers (design §2, §3).

* f(x, y) = x² − y² + 3xy: (0, 0) is a local Nash point (and a local minimax point);
* f(x, y) = −3x² − y² + 4xy: (0, 0) is a local minimax point but not a local Nash point:
  ∂²f/∂x² = −6 < 0, yet the Schur complement −6 − 4·(−2)⁻¹·4 = 2 > 0.
"""

from __future__ import annotations

import math

import pytest
import torch

from robustgame import check_equilibrium, make


def nash_game(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return (x**2 - y**2 + 3 * x * y).sum()


def minimax_game(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return (-3 * x**2 - y**2 + 4 * x * y).sum()


def players(x0: float, y0: float) -> tuple[torch.nn.Parameter, torch.nn.Parameter]:
    return (torch.nn.Parameter(torch.tensor([x0], dtype=torch.float64)),
            torch.nn.Parameter(torch.tensor([y0], dtype=torch.float64)))


def play(name: str, game, x0: float, y0: float, lr: float, steps: int, **options) -> list[float]:
    x, y = players(x0, y0)
    solver = make("solver", name, min_params=[x], max_params=[y], lr_min=lr, lr_max=lr, **options)
    dist = []
    for _ in range(steps):
        solver.step(lambda: game(x, y))
        dist.append(math.hypot(x.item(), y.item()))
    return dist


# Adam with β1 = 0.9 circles this rotational game (momentum feeds the rotation; cf. Gidel et al.,
# "Negative momentum for improved game dynamics", 2019), so it is run with β1 = 0.5 here.
@pytest.mark.parametrize("name, lr, steps, options", [
    ("alternating_adam", 0.01, 1000, {"betas": (0.5, 0.999)}),
    ("simultaneous_gda", 0.05, 400, {}),
    ("follow_the_ridge", 0.05, 400, {}),
])
def test_every_solver_converges_to_the_nash_point(name: str, lr: float, steps: int, options: dict) -> None:
    dist = play(name, nash_game, 1.0, -0.5, lr, steps, **options)
    assert dist[-1] < 1e-8, dist[-1]
    x, y = players(0.0, 0.0)
    report = check_equilibrium(lambda: nash_game(x, y), [x], [y])
    assert report.is_local_nash and report.is_local_minimax
    assert report.verdict == "local Nash, local minimax"
    assert report.hess_min_eig == pytest.approx(2.0) and report.hess_max_eig == pytest.approx(-2.0)
    assert report.schur_min_eig == pytest.approx(2.0 + 9.0 / 2.0)


def test_check_at_a_non_stationary_point() -> None:
    x, y = players(1.0, -0.5)
    report = check_equilibrium(lambda: nash_game(x, y), [x], [y])
    assert not report.first_order and not report.is_local_nash and not report.is_local_minimax
    assert report.grad_norm_min == pytest.approx(abs(2 * 1.0 + 3 * -0.5))
    assert report.grad_norm_max == pytest.approx(abs(-2 * -0.5 + 3 * 1.0))
    assert report.grad_norm_min_rel == pytest.approx(0.5 / 1.0)
    assert "not a stationary point" in report.verdict


def test_simultaneous_gda_is_repelled_from_the_minimax_point() -> None:
    # the SGDA map is I + η [[6, −4], [4, −2]], whose eigenvalue 1 + 2η > 1 for every η > 0
    dist = play("simultaneous_gda", minimax_game, 1e-3, 1e-3, 0.05, 100)
    assert dist[-1] > 100 * math.hypot(1e-3, 1e-3)
    assert dist[-1] > dist[50] > dist[10]


def test_follow_the_ridge_converges_to_the_minimax_point() -> None:
    # same step sizes; the ridge correction makes the Jacobian's eigenvalues 1 − η·2 (Schur
    # complement 2) and 1 + η·(−2) (∇²yy), both inside the unit circle
    dist = play("follow_the_ridge", minimax_game, 1.0, 0.5, 0.05, 300, damping=0.0)
    assert dist[-1] < 1e-10, dist[-1]
    # with the default damping the fixed point is the same, only the rate changes slightly
    assert play("follow_the_ridge", minimax_game, 1.0, 0.5, 0.05, 300)[-1] < 1e-8


@pytest.mark.parametrize("method", ["auto", "double_backward", "finite_difference"])
def test_check_says_not_nash_but_minimax(method: str) -> None:
    x, y = players(0.0, 0.0)
    report = check_equilibrium(lambda: minimax_game(x, y), [x], [y], method=method)
    assert report.first_order
    assert not report.is_local_nash and report.is_local_minimax
    assert report.verdict == "not a local Nash, local minimax"
    assert report.hess_min_eig == pytest.approx(-6.0, abs=1e-6)
    assert report.hess_max_eig == pytest.approx(-2.0, abs=1e-6)
    assert report.schur_min_eig == pytest.approx(2.0, abs=1e-6)
    assert report.method == ("finite_difference" if method == "finite_difference" else "double_backward")
