"""K maximiser steps per minimiser step, and a maximiser without parameters (per-sample adversary)."""

from __future__ import annotations

import math

import pytest
import torch

from robustgame import make
from robustgame.errors import InvalidInputError


def _pair(x0: float = 0.3, y0: float = -0.2):
    return (torch.nn.Parameter(torch.tensor([x0], dtype=torch.float64)),
            torch.nn.Parameter(torch.tensor([y0], dtype=torch.float64)))


def _f(x, y):  # non-quadratic coupling, so every re-evaluation matters
    return (x**2 + torch.sin(x) * torch.tanh(2 * y) - y**2).sum()


def _grad(fn, wrt):
    return torch.autograd.grad(fn(), [wrt])[0].detach()


def test_sgda_max_steps_is_the_hand_unrolled_iteration() -> None:
    x, y = _pair()
    make("solver", "simultaneous_gda", min_params=[x], max_params=[y], lr_min=0.1, lr_max=0.2,
         max_steps=3).step(lambda: _f(x, y))
    a, b = _pair()
    gx, gy = _grad(lambda: _f(a, b), a), _grad(lambda: _f(a, b), b)  # both at the common point
    with torch.no_grad():
        a -= 0.1 * gx
        b += 0.2 * gy
    for _ in range(2):  # then two ascent steps at the new x
        g = _grad(lambda: _f(a, b), b)
        with torch.no_grad():
            b += 0.2 * g
    torch.testing.assert_close(x, a, rtol=0, atol=1e-15)
    torch.testing.assert_close(y, b, rtol=0, atol=1e-15)


def test_alternating_max_steps_matches_torch_adam() -> None:
    x, y = _pair()
    make("solver", "alternating_adam", min_params=[x], max_params=[y], lr_min=0.1, lr_max=0.05,
         max_steps=3).step(lambda: _f(x, y))
    a, b = _pair()
    opt_a, opt_b = torch.optim.Adam([a], lr=0.1), torch.optim.Adam([b], lr=0.05, maximize=True)
    opt_a.zero_grad()
    _f(a, b).backward()
    opt_a.step()
    for _ in range(3):
        opt_b.zero_grad()
        _f(a, b).backward()
        opt_b.step()
    torch.testing.assert_close(x, a, rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(y, b, rtol=1e-12, atol=1e-14)


def _play(name: str, max_steps: int, steps: int = 300) -> float:
    """f = −3x² − y² + 4xy: (0, 0) is a local minimax point but not a local Nash point."""
    x, y = _pair(0.1, -0.1)
    solver = make("solver", name, min_params=[x], max_params=[y], lr_min=0.05, lr_max=0.05, max_steps=max_steps)
    for _ in range(steps):
        solver.step(lambda: (-3 * x**2 - y**2 + 4 * x * y).sum())
    return math.hypot(x.item(), y.item())


def test_more_maximiser_steps_turn_repulsion_into_convergence() -> None:
    """Plain simultaneous GDA is repelled from the minimax point (its Jacobian has eigenvalue
    1 + 2η); with 20 ascent steps per descent step the maximiser tracks y*(x) = 2x and the
    pair converges (x ← (1 − 2η) x)."""
    assert _play("simultaneous_gda", 1) > 1e3
    assert _play("simultaneous_gda", 20) < 1e-12
    assert _play("follow_the_ridge", 3) < 1e-12  # still converges with extra ascent steps


@pytest.mark.parametrize("name", ["alternating_adam", "simultaneous_gda", "follow_the_ridge"])
def test_an_empty_max_set_steps_the_minimiser_alone(name: str) -> None:
    """A per-sample adversary holds no parameters: the solver is then the minimiser's optimizer,
    on 𝒥 at the best response the closure computes itself (in closed form here)."""
    x, _ = _pair()

    def closure():  # max_y of x² + sin(x)·y − y² is at y = sin(x)/2, held fixed (Danskin)
        y_star = (torch.sin(x) / 2).detach()
        return (x**2 + torch.sin(x) * y_star - y_star**2).sum()

    solver = make("solver", name, min_params=[x], max_params=[], lr_min=0.1, lr_max=0.1)
    log = solver.step(closure)
    assert log["grad_norm_max"] == 0.0
    a, _ = _pair()
    ref = torch.optim.Adam([a], lr=0.1) if name == "alternating_adam" else torch.optim.SGD([a], lr=0.1)
    ref.zero_grad()
    y_star = (torch.sin(a) / 2).detach()
    (a**2 + torch.sin(a) * y_star - y_star**2).sum().backward()
    ref.step()
    torch.testing.assert_close(x, a, rtol=1e-12, atol=1e-14)
    assert set(solver.state_dict())  # checkpoints still work
    with pytest.raises(InvalidInputError, match="min_params holds no tensor"):
        make("solver", name, min_params=[], max_params=[x], lr_min=0.1, lr_max=0.1)


@pytest.mark.parametrize("name", ["alternating_adam", "simultaneous_gda", "follow_the_ridge"])
def test_bad_max_steps_is_named(name: str) -> None:
    x, y = _pair()
    for bad in (0, 1.5, True):
        with pytest.raises(InvalidInputError, match="max_steps must be a positive integer"):
            make("solver", name, min_params=[x], max_params=[y], lr_min=0.1, lr_max=0.1, max_steps=bad)
