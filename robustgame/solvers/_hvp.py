"""Hessian-vector products of a scalar closure and a damped conjugate-gradient solve.

Two ways to get ``H v`` for the Hessian H of a scalar 𝒥(θ):

* double backward: ``∇(∇𝒥 · v)``, exact, one extra backward pass per product; needs every op
  in the closure to be twice differentiable;
* central differences of gradients: ``(∇𝒥(θ + εv) − ∇𝒥(θ − εv)) / 2ε``, two closure
  evaluations and backward passes per product; works for any closure with first derivatives
  (cuDNN RNNs, custom autograd Functions with a non-differentiable backward), error O(ε²).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence, TypeVar

import numpy as np
import torch
from torch import Tensor

from robustgame.errors import InvalidInputError

__all__ = ["conjugate_gradient", "CGResult", "hvp_double_backward", "fd_step_size", "lanczos_extremes",
           "LanczosResult"]

V = TypeVar("V")


@dataclass
class CGResult:
    """Outcome of :func:`conjugate_gradient`: the solution, ``‖b − A x‖ / ‖b‖``, the
    iterations taken, and whether a direction of non-positive curvature stopped it."""

    x: object
    residual: float
    iterations: int
    negative_curvature: bool


def conjugate_gradient(
    matvec: Callable[[V], V],
    b: V,
    dot: Callable[[V, V], Tensor],
    x0: V | None = None,
    tol: float = 1e-6,
    max_iter: int = 50,
) -> CGResult:
    """Solve ``A x = b`` for a symmetric positive definite A given only as ``matvec``.

    Works on any vector type with ``+``, ``-`` and scalar ``*`` (tensors, TensorDicts). Stops
    when ``‖r‖ ≤ tol · ‖b‖`` or after ``max_iter`` iterations; a warm start ``x0`` is used only
    if its residual is smaller than ‖b‖. If a search direction p has
    ``pᵀAp ≤ 0`` (A is not positive definite there), it stops and returns the current
    iterate (truncated CG, as in Steihaug's method) with ``negative_curvature=True``.
    """
    b_norm = float(dot(b, b).sqrt())
    if b_norm == 0.0:
        return CGResult(b * 0.0, 0.0, 0, False)
    x, r = b * 0.0, b
    rr = b_norm**2
    if x0 is not None:
        r0 = b - matvec(x0)
        rr0 = float(dot(r0, r0))
        if rr0 < rr:  # a warm start worse than zero is dropped
            x, r, rr = x0, r0, rr0
    p = r
    it = 0
    negative = False
    while it < max_iter and rr ** 0.5 > tol * b_norm:
        Ap = matvec(p)
        pAp = float(dot(p, Ap))
        if pAp <= 0.0:
            negative = True
            break
        alpha = rr / pAp
        x = x + p * alpha
        r = r - Ap * alpha
        rr_new = float(dot(r, r))
        p = r + p * (rr_new / rr)
        rr = rr_new
        it += 1
    return CGResult(x, rr ** 0.5 / b_norm, it, negative)


def hvp_double_backward(grads: Sequence[Tensor], wrt: Sequence[Tensor], vectors: Sequence[Tensor]) -> list[Tensor]:
    """``∂/∂wrt Σ_i ⟨grads_i, vectors_i⟩`` with the graph of ``grads`` kept for further products.

    ``grads`` must come from ``torch.autograd.grad(..., create_graph=True)``; entries that
    carry no graph (their second derivative is zero) are skipped.
    """
    pairs = [(g, v) for g, v in zip(grads, vectors, strict=True) if g.requires_grad]
    if not pairs:
        return [torch.zeros_like(w) for w in wrt]
    out = torch.autograd.grad([g for g, _ in pairs], list(wrt), grad_outputs=[v.detach() for _, v in pairs],
                              retain_graph=True, allow_unused=True, materialize_grads=True)
    return [o.detach() for o in out]


def fd_step_size(dtype: torch.dtype, scale: float = 1.0) -> float:
    """A central-difference step: ``eps^(1/3) · max(1, scale)`` balances truncation O(h²)
    against rounding O(eps/h) (about 6e-6 in float64, 5e-3 in float32)."""
    return float(torch.finfo(dtype).eps) ** (1.0 / 3.0) * max(1.0, scale)


def verdict_lanczos_tol(lanczos_tol: float | None, eig_rtol: float) -> float:
    """Lanczos's tolerance for an eigenvalue verdict with relative tolerance ``eig_rtol``: as
    given, or by default a tenth of it. Each Ritz value is then within a tenth of the verdict's
    tolerance of an eigenvalue (both are relative to the operator's largest |eigenvalue|): as
    sharp as the verdict can use. On the lane change's 47k-parameter forecaster (the
    per-sample check, H_ff and the Schur complement) this took 167 and 207 steps where 1e-6
    took 195 and 275; the smallest eigenvalues moved by 0.002 and 0.008, against a verdict
    tolerance of 2.4 there."""
    if lanczos_tol is None:
        return eig_rtol / 10.0
    if not lanczos_tol > 0:
        raise InvalidInputError(f"lanczos_tol must be > 0 (or None: eig_rtol / 10), got {lanczos_tol!r}")
    return float(lanczos_tol)


@dataclass
class LanczosResult:
    """Extreme eigenvalue estimates of :func:`lanczos_extremes`, their residual bounds
    ``|β_m s_m|`` (each Ritz value is within its bound of an eigenvalue), the number of
    products used and whether the requested ends met the tolerance."""

    smallest: float
    largest: float
    residual_smallest: float
    residual_largest: float
    iterations: int
    converged: bool
    #: the unit Ritz vector ``[dim]`` of ``smallest`` (with ``ritz_vector=True``), e.g. to start
    #: the Lanczos run of a nearby operator
    vector_smallest: Tensor | None = None


def _tridiagonal_extremes(alphas: list[float], betas: list[float]) -> tuple[tuple[float, float], tuple[np.ndarray, np.ndarray]]:
    """The smallest and largest eigenvalue of the symmetric tridiagonal T (diagonal ``alphas``,
    off-diagonal ``betas``) and their unit eigenvectors ``[m]`` (Lanczos needs their last
    components, and the smallest one's Ritz vector at the end).

    Only the two wanted eigenpairs, by bisection and inverse iteration (LAPACK stebz/stein):
    O(m) each, where a dense eigendecomposition of T costs O(m³) and, redone at every Lanczos
    step, came to seconds at m ≈ 300. They agree with it to rounding (~1e-16 relative)."""
    from scipy.linalg import eigh_tridiagonal

    m = len(alphas)
    if m == 1:
        return (alphas[0], alphas[0]), (np.ones(1), np.ones(1))
    d, e = np.asarray(alphas, dtype=np.float64), np.asarray(betas, dtype=np.float64)
    try:
        lo, s_lo = eigh_tridiagonal(d, e, select="i", select_range=(0, 0))
        hi, s_hi = eigh_tridiagonal(d, e, select="i", select_range=(m - 1, m - 1))
    except np.linalg.LinAlgError:  # inverse iteration did not converge: the dense route
        theta, S = np.linalg.eigh(np.diag(d) + np.diag(e, 1) + np.diag(e, -1))
        return (float(theta[0]), float(theta[-1])), (S[:, 0], S[:, -1])
    return (float(lo[0]), float(hi[0])), (s_lo[:, 0], s_hi[:, 0])


def lanczos_extremes(
    matvec: Callable[[Tensor], Tensor],
    dim: int,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
    tol: float = 1e-6,
    max_iter: int = 300,
    need: tuple[str, ...] = ("smallest", "largest"),
    seed: int = 0,
    start: Tensor | None = None,
    ritz_vector: bool = False,
) -> LanczosResult:
    """Smallest and largest eigenvalue of a symmetric operator ``matvec`` on vectors ``[dim]``.

    Plain (unrestarted) Lanczos with full re-orthogonalisation, which keeps the Krylov basis
    orthogonal in floating point, so no spurious copies of converged eigenvalues appear and
    a slightly inexact ``matvec`` (an inner CG solve) is tolerated. It stops when the Ritz
    residual bound of each end in ``need`` is at most ``tol · max(|θ_min|, |θ_max|)``, when
    the Krylov space becomes invariant (then the values are exact), or after ``max_iter``
    products. The basis is kept in ``dtype`` (float64 by default) whatever matvec's dtype.

    ``start`` ``[dim]``: a guess of the wanted eigenvector (e.g. the Ritz vector of a nearby
    operator, ``ritz_vector=True``), mixed in equal parts with the seeded random vector, so
    every eigenvector keeps most of the share a random start gives it. On the lane change's
    Schur complement, started from H_ff's smallest Ritz vector, it took 122 and 59 steps where
    a random start took 207 and 160 (two runs), for the same eigenvalue to the tolerance.
    """
    gen = torch.Generator(device="cpu").manual_seed(seed)
    q = torch.randn(dim, generator=gen, dtype=torch.float64).to(device=device, dtype=dtype)
    if start is not None:
        if tuple(start.shape) != (dim,) or not bool(torch.isfinite(start).all()) or not float(start.norm()) > 0:
            raise InvalidInputError(f"start must be a finite, nonzero vector [{dim}], got shape {list(start.shape)}")
        start = start.detach().to(device=device, dtype=dtype)
        q = start / start.norm() + q / q.norm()
    steps = min(max_iter, dim)
    # the basis lives in one preallocated [steps, dim] buffer, so that the re-orthogonalisation
    # reads a contiguous view Q = basis[:j + 1] instead of stacking j vectors anew every step
    # (that copy, O(j·dim) per step, cost more than the products themselves on a 3e4-parameter net)
    basis = torch.empty(steps, dim, dtype=dtype, device=device)
    basis[0] = q / q.norm()
    alphas: list[float] = []
    betas: list[float] = []
    lo = hi = 0.0
    r_lo = r_hi = float("inf")
    converged = False
    for j in range(steps):
        q = basis[j]
        w = matvec(q).to(dtype)
        alpha = float(torch.dot(q, w))
        alphas.append(alpha)
        Q = basis[: j + 1]
        for _ in range(2):  # classical Gram-Schmidt twice is enough for full orthogonality
            w = w - Q.T @ (Q @ w)
        beta = float(w.norm())
        theta, (s_lo, s_hi) = _tridiagonal_extremes(alphas, betas)
        lo, hi = theta[0], theta[1]
        r_lo, r_hi = abs(beta * float(s_lo[-1])), abs(beta * float(s_hi[-1]))
        scale = max(abs(lo), abs(hi), 1e-300)
        invariant = beta <= 1e-12 * scale * max(1.0, math.sqrt(dim)) or j == dim - 1
        ok = all((r_lo if end == "smallest" else r_hi) <= tol * scale for end in need)
        if invariant or ok or j == steps - 1:
            converged = invariant or ok
            break
        betas.append(beta)
        basis[j + 1] = w / beta
    vec = None
    if ritz_vector and alphas:  # the basis times the smallest eigenvector of the final T
        vec = basis[: len(alphas)].T @ torch.from_numpy(np.ascontiguousarray(s_lo)).to(basis)
        vec = vec / vec.norm()
    return LanczosResult(lo, hi, r_lo, r_hi, len(alphas), converged, vec)
