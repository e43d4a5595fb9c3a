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

from robustgame.controllers._native_factor import RowFactors
from robustgame.controllers._native_qp import ActiveSet, NativeQP

__all__ = ["correction"]


def correction(
    qp: NativeQP, x0: Tensor, ref: Tensor, aset: ActiveSet, factor: RowFactors,
    bounds: tuple[Tensor, Tensor, Tensor, Tensor] | None = None, y: Tensor | None = None,
) -> Tensor:
    """``dz`` ``[M, nz]`` of rows x0 ``[M, n]``, ref ``[M, F·q]`` on their active sets (see the module
    docstring), differentiable in x0 and ref, to any order. ``bounds``: these rows'
    ``qp.bounds(x0, ref, source=True)`` if already computed; ``y`` ``[M, p]``: the multipliers of
    these very active sets and inputs if the search already solved for them (its final solve is
    this one: the forward then costs one product instead of a second solve)."""
    return _Correction.apply(x0, ref, qp, aset, factor, bounds, y)


def _vjp(qp: NativeQP, factor: tuple[Tensor, Tensor, Tensor, Tensor], src: Tensor, grad: Tensor) -> tuple[Tensor, Tensor]:
    """``(∂/∂x0 [M, n], ∂/∂ref [M, F·q])`` of ``⟨grad, dz⟩`` for upstream ``grad`` ``[M, nz]``;
    ``factor``: ``(order, L, comp, active)`` of the rows' :class:`RowFactors`."""
    M = grad.shape[0]
    s = qp.dual_solve(grad @ qp.AHinv.T, *factor)  # S⁻¹ A_𝒜 H⁻¹ ḡ (S symmetric), zero off 𝒜
    # each active row's bound is its raw row's: raw_bound − raw_ox x0 − raw_or Rf
    d = s @ qp.W_in  # [M, n + F·q]
    if not qp.fixed_bounds:
        d = d - grad.new_zeros(M, qp.raw_ox.shape[0]).scatter_add(1, src, s) @ qp.raw_in
    return d[:, : qp.n], d[:, qp.n:]


class _Correction(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x0: Tensor, ref: Tensor, qp: NativeQP, aset: ActiveSet, factor: RowFactors,
                bounds: tuple[Tensor, ...] | None, y: Tensor | None) -> Tensor:
        lo, hi, src_lo, src_hi = qp.bounds(x0, ref, source=True) if bounds is None else bounds
        if y is None:
            dz, _ = qp.correction(x0, ref, lo, hi, aset, factor)
        else:
            dz = -(y @ qp.AHinv)
        # the factor is read again by the backward: registering keeps a later call from writing over it
        # while this node may still run (see _native_factor); saving it also lets autograd's version
        # check catch a write anyway
        ctx.qp = qp
        factor.hold(ctx)
        # inactive rows get s = 0, so their source does not matter
        ctx.save_for_backward(factor.order, factor.L, factor.comp, factor.active, torch.where(aset.upper, src_hi, src_lo))
        return dz

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:
        order, L, comp, active, src = ctx.saved_tensors
        if order.shape[1] == 0:  # no active row anywhere: dz is constant
            gx, gr = None, None
        else:
            gx, gr = _vjp(ctx.qp, (order, L, comp, active), src, grad)
        return gx, gr, None, None, None, None, None
