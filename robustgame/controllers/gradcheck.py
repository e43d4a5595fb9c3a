"""A finite-difference check of a controller's gradients, for users who write their own.

Example::

    >>> import torch, robustgame as rg
    >>> from robustgame.controllers import check_gradients
    >>> ctrl = rg.make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=5)
    >>> result = check_gradients(ctrl, torch.ones(3, 1), torch.randn(3, 5, 1))
    >>> result.passed
    True
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor

from robustgame.errors import InvalidInputError

__all__ = ["GradientCheck", "check_gradients"]


@dataclass
class GradientCheck:
    """What :func:`check_gradients` found.

    Attributes:
        passed: every batch row has ``abs error ≤ atol + tol · scale`` (scale = the row's
            largest finite-difference gradient entry).
        max_abs_error: the largest |autograd − finite difference| over all entries.
        max_rel_error: the largest per-row ratio ``abs error / scale``.
        worst_row: the batch row with the largest relative error.
        row_rel_errors: ``[N]`` per-row relative errors.
        grad: ``[N, n + F·q]`` autograd gradient (x0 entries first, then the flattened reference).
        fd_grad: ``[N, n + F·q]`` central finite-difference gradient, same layout.
        eps, tol, atol: the settings used.
    """

    passed: bool
    max_abs_error: float
    max_rel_error: float
    worst_row: int
    row_rel_errors: Tensor
    grad: Tensor
    fd_grad: Tensor
    eps: float
    tol: float
    atol: float

    def __str__(self) -> str:
        verdict = "passed" if self.passed else "FAILED"
        return (
            f"gradient check {verdict}: max abs error {self.max_abs_error:.3g}, max rel error "
            f"{self.max_rel_error:.3g} (row {self.worst_row}); eps={self.eps:g}, tol={self.tol:g}, atol={self.atol:g}"
        )


def _solver(controller: Any) -> Callable[[Tensor, Tensor], tuple[Tensor, Tensor]]:
    if hasattr(controller, "solve"):
        return controller.solve
    if callable(controller):
        return controller
    raise TypeError(f"controller must have a solve(x0, reference) method or be callable, got {type(controller).__name__}")


def check_gradients(
    controller: Any,
    x0: Tensor,
    reference: Tensor,
    eps: float = 1e-6,
    tol: float = 1e-4,
    atol: float | None = None,
    seed: int = 0,
) -> GradientCheck:
    """Compare a controller's gradients with central finite differences, in float64.

    The scalar checked is a random linear functional ``L = Σ w_x·x + Σ w_u·u`` of the plan
    ``(x, u) = controller.solve(x0, reference)`` (weights drawn from ``seed``). Its autograd
    gradient with respect to x0 ``[N, n]`` and the reference ``[N, F, q]`` is compared, entry by
    entry, with ``(L(θ + eps·e_j) − L(θ − eps·e_j)) / (2·eps)``.

    Batch rows are independent problems (part of the controller contract), so coordinate j
    is perturbed in every row at once: the check costs ``2·(n + F·q)`` batched solves, not
    ``2·N·(n + F·q)``. A controller that couples rows fails the check.

    Choosing ``eps``: the finite difference has a truncation error ~eps² (it is exact for a
    piecewise-linear solution map away from active-set changes) and a solver-noise error
    ~(solver tolerance)/eps. For exact solvers (closed forms, active-set polish) 1e-6 is
    fine; for interior-point solvers at tolerance ~1e-10 use ~1e-5. Instances that sit
    within ``eps`` of an active-set change have no unique gradient; keep ``eps`` small.

    Args:
        controller: an object with ``solve(x0, reference) -> (x, u)`` or such a callable.
        x0: ``[N, n]`` initial states (any float dtype; the check runs in float64).
        reference: ``[N, F, q]`` references.
        eps: finite-difference step (finite, > 0).
        tol: relative tolerance per batch row (finite, ≥ 0).
        atol: absolute tolerance per batch row (default: ``tol``; finite, ≥ 0).
        seed: seed of the random weights of L.

    Raises:
        InvalidInputError: ``eps`` not a finite positive number, or ``tol`` / ``atol`` not
            finite and non-negative.

    Returns:
        A :class:`GradientCheck`; ``result.passed`` is the verdict, ``str(result)`` a summary.
    """
    eps = _setting("eps", eps, positive=True)
    tol = _setting("tol", tol)
    atol = tol if atol is None else _setting("atol", atol)
    # the solver runs 2·(n + F·q) + 2 times: repeat each distinct warning once, with a count
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = _check(_solver(controller), x0, reference, eps, tol, atol, seed)
    counts: dict[tuple[type[Warning], str], int] = {}
    for w in caught:
        key = (w.category, str(w.message))
        counts[key] = counts.get(key, 0) + 1
    for (category, message), k in counts.items():
        warnings.warn(f"{message} [{k} of the check's solves]", category, stacklevel=2)
    return result


def _setting(name: str, value: Any, positive: bool = False) -> float:
    """``value`` as a finite float, > 0 (``positive``) or ≥ 0; else an :class:`InvalidInputError`.

    A step ``eps`` of 0 divides by zero (every finite difference is NaN, and the check reads
    "FAILED ... nan"); a negative one swaps the two sides of the difference."""
    bad = isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating))
    v = float("nan") if bad else float(value)
    if bad or not math.isfinite(v) or v < 0 or (positive and v == 0):
        need = "a finite number > 0" if positive else "a finite number >= 0"
        hint = (" for exact solvers, about 1e-5 for interior-point ones" if name == "eps"
                else "")
        raise InvalidInputError(f"check_gradients: {name} must be {need}, got {value!r}; pass e.g. "
                                f"{name}={'1e-6' if name == 'eps' else '1e-4'}{hint}")
    return v


def _check(
    solve: Callable[[Tensor, Tensor], tuple[Tensor, Tensor]],
    x0: Tensor,
    reference: Tensor,
    eps: float,
    tol: float,
    atol: float,
    seed: int,
) -> GradientCheck:
    x0 = x0.detach().to(torch.float64)
    reference = reference.detach().to(torch.float64)
    N, n = x0.shape
    F, q = reference.shape[1:]

    with torch.no_grad():
        x_shape, u_shape = (t.shape for t in solve(x0, reference))
    gen = torch.Generator().manual_seed(seed)
    w_x = torch.randn(x_shape, generator=gen, dtype=torch.float64)
    w_u = torch.randn(u_shape, generator=gen, dtype=torch.float64)

    def functional(x0_: Tensor, ref_: Tensor) -> Tensor:
        """Per-row values ``[N]`` of L."""
        x, u = solve(x0_, ref_)
        return (w_x * x.to(torch.float64)).flatten(1).sum(1) + (w_u * u.to(torch.float64)).flatten(1).sum(1)

    x0_req = x0.clone().requires_grad_(True)
    ref_req = reference.clone().requires_grad_(True)
    g_x0, g_ref = torch.autograd.grad(functional(x0_req, ref_req).sum(), (x0_req, ref_req), allow_unused=True)
    g_x0 = torch.zeros_like(x0) if g_x0 is None else g_x0
    g_ref = torch.zeros_like(reference) if g_ref is None else g_ref
    grad = torch.cat([g_x0, g_ref.reshape(N, F * q)], 1)

    theta = torch.cat([x0, reference.reshape(N, F * q)], 1)
    fd = torch.empty_like(theta)
    with torch.no_grad():
        for j in range(theta.shape[1]):
            values = []
            for sign in (1.0, -1.0):
                t = theta.clone()
                t[:, j] += sign * eps
                values.append(functional(t[:, :n], t[:, n:].reshape(N, F, q)))
            fd[:, j] = (values[0] - values[1]) / (2 * eps)

    err = (grad - fd).abs().amax(1)
    scale = fd.abs().amax(1)
    rel = err / scale.clamp_min(1e-12)
    ok = bool((err <= atol + tol * scale).all())
    worst = int(rel.argmax())
    return GradientCheck(
        passed=ok,
        max_abs_error=float(err.max()),
        max_rel_error=float(rel.max()),
        worst_row=worst,
        row_rel_errors=rel,
        grad=grad,
        fd_grad=fd,
        eps=eps,
        tol=tol,
        atol=atol,
    )
