"""The differentiable final solve of ``mpc_native`` as one autograd node with a short backward.

With the active set 𝒜 of a row fixed, its solution is the unconstrained one plus a correction
that is linear in (x0, Rf):

    dz = A_𝒜H⁻¹ᵀ S⁻¹ r,     r = b_𝒜 + A_𝒜H⁻¹g,     S = A_𝒜H⁻¹A_𝒜ᵀ

(:meth:`NativeQP.correction <robustgame.controllers._native_qp.NativeQP.correction>`), where
``b_𝒜`` holds each active row's bound (the raw bound it was merged from, an affine function of
x0 and Rf) and ``A H⁻¹ g = Wx x0 + Wr Rf``. Recorded op by op, its backward is some thirty
autograd nodes (the merge of parallel bounds, gathers, scatters); as one node it is

    s = S⁻¹ (A_𝒜H⁻¹ ḡ),   ∂/∂(x0, Rf) = sᵀ [Wx, Wr] − (sᵀ P_src) [raw_ox, raw_or]

with ``P_src`` the scatter of each active row to its raw bound: a handful of operations with the
search's Cholesky factor. The backward is written in differentiable operations of the incoming
gradient, so ``create_graph=True`` (Hessian-vector products through the controller) still
works; the map is affine, so its own second derivative is zero.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from robustgame.controllers._native_qp import ActiveSet, NativeQP

__all__ = ["correction"]


def correction(
    qp: NativeQP, x0: Tensor, ref: Tensor, aset: ActiveSet, factor: tuple[Tensor, Tensor, Tensor] | None,
    bounds: tuple[Tensor, Tensor, Tensor, Tensor] | None = None,
) -> Tensor:
    """``dz`` ``[M, nz]`` of rows x0 ``[M, n]``, ref ``[M, F·q]`` on their active sets (see the module
    docstring), differentiable in x0 and ref, to any order. ``bounds``: these rows'
    ``qp.bounds(x0, ref, source=True)`` if already computed."""
    return _Correction.apply(x0, ref, qp, aset, factor, bounds)


def _vjp(qp: NativeQP, order: Tensor, L: Tensor, src: Tensor, grad: Tensor) -> tuple[Tensor, Tensor]:
    """``(∂/∂x0 [M, n], ∂/∂ref [M, F·q])`` of ``⟨grad, dz⟩`` for upstream ``grad`` ``[M, nz]``."""
    M = grad.shape[0]
    pad = grad.new_zeros(M, 1)
    t = torch.cat([grad @ qp.AHinv.T, pad], 1).gather(1, order)  # A_𝒜 H⁻¹ ḡ (padding reads the 0)
    s_act = torch.cholesky_solve(t.unsqueeze(-1), L).squeeze(-1)  # zero on the padding (S symmetric)
    s = torch.cat([grad.new_zeros(M, qp.p), pad], 1).scatter(1, order, s_act)[:, : qp.p]
    # each active row's bound is its raw row's: raw_bound − raw_ox x0 − raw_or Rf
    s_raw = grad.new_zeros(M, qp.raw_ox.shape[0]).scatter_add(1, src, s)
    d = s @ qp.W_in - s_raw @ qp.raw_in  # [M, n + F·q]
    return d[:, : qp.n], d[:, qp.n:]


class _Correction(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x0: Tensor, ref: Tensor, qp: NativeQP, aset: ActiveSet,
                factor: tuple[Tensor, Tensor, Tensor] | None, bounds: tuple[Tensor, ...] | None) -> Tensor:
        lo, hi, src_lo, src_hi = qp.bounds(x0, ref, source=True) if bounds is None else bounds
        dz, (order, _, L) = qp.correction(x0, ref, lo, hi, aset, factor)
        ctx.qp, ctx.order, ctx.L = qp, order, L
        # inactive rows get s = 0, so their source does not matter
        ctx.src = torch.where(aset.upper, src_hi, src_lo)
        return dz

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:
        if ctx.order.shape[1] == 0:  # no active row anywhere: dz is constant
            gx, gr = None, None
        else:
            gx, gr = _vjp(ctx.qp, ctx.order, ctx.L, ctx.src, grad)
        return gx, gr, None, None, None, None
