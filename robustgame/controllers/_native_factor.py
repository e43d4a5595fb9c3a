"""The per-row Cholesky factors of ``mpc_native``'s active sets, kept between calls and patched.

For the active set 𝒜 of a batch row the equality-constrained solve needs the Cholesky factor of
its dual block ``S = A_𝒜 H⁻¹ A_𝒜ᵀ`` (``k × k``, padded to the batch's largest ``K`` with an
identity block). Factoring every row is the expensive part of a solve at robot sizes: at
n = 12, m = 6, F = 50 with ~160 active bounds per row, one batched factorisation of 256 rows
reads and writes ~55 MB and takes ~45 ms on one core, five times the whole closed-form plan.
Between the calls of a game the active sets barely change (references that move by 1e-2 flip
one bound in ~8 % of the rows), so the factors are kept between calls and only the rows whose
set changed are factored again and written in place.

In place is safe only when nothing else still reads the buffer: the autograd tape of an earlier
call whose backward has not run yet (or whose graph was retained) holds it. Each such autograd
node registers itself with :meth:`RowFactors.hold`; a write while a registered node is alive and
still has its saved tensors first copies the buffer (copy-on-write), so a pending or repeated
backward never sees another call's factor. A node whose backward ran without ``retain_graph``
has freed them and no longer blocks an in-place write.
"""

from __future__ import annotations

import weakref
from typing import Any

import torch
from torch import Tensor

__all__ = ["RowFactors", "chol_solve"]


def chol_solve(L: Tensor, b: Tensor) -> Tensor:
    """``S⁻¹ b`` ``[M, k]`` for ``S = L Lᵀ``, L ``[M, k, k]`` lower triangular, b ``[M, k]``.

    Two triangular solves rather than ``torch.cholesky_solve`` from k = 17 on: on the CPU the
    latter was 2–6× slower there for a batch of one right-hand side each (256 rows of k = 163:
    24 ms against 4.5 ms; 1000 of k = 40: 2.9 against 1.4 ms), and faster for small blocks
    (8000 of k = 4: 0.56 against 0.93 ms). Differentiable in b (and L) to any order.
    """
    if L.shape[-1] <= 16:
        return torch.cholesky_solve(b.unsqueeze(-1), L).squeeze(-1)
    w = torch.linalg.solve_triangular(L, b.unsqueeze(-1), upper=False)
    return torch.linalg.solve_triangular(L.mT, w, upper=True).squeeze(-1)


class RowFactors:
    """Factors of ``M`` rows, one per row of one of two kinds (``comp`` ``[M]`` bool):

    * dual (``comp`` false): the Cholesky factor of ``S = A_𝒜 H⁻¹ A_𝒜ᵀ + δI``; ``order`` lists the
      active constraint rows (indices ``< p``), padded with ``p``;
    * complement (``comp`` true, only when every constraint bounds one decision variable): the
      factor of ``H_ff``, the Hessian on the free variables; ``order`` lists them as ``p + 1 + i``
      (variable i), padded with ``p + 1 + nz``. Then ``S⁻¹ = H_aa − H_af H_ff⁻¹ H_fa`` (a Schur
      complement), so a row with more active than free variables factors the smaller block.

    ``order`` ``[M, K]``, ``L`` ``[M, K, K]`` (``blockdiag(L_·, I)`` per row), ``active`` ``[M, p]``
    the active sets factored. ``rows`` ``[M]`` are the batch rows they belong to and ``N`` the
    batch size (for a warm start of the next call of that size).
    """

    #: columns added when a patch needs a larger K, so that the next few growths need no copy
    SLACK = 4

    def __init__(self, order: Tensor, L: Tensor, comp: Tensor, active: Tensor, p: int, nz: int,
                 rows: Tensor | None = None, N: int | None = None) -> None:
        self.order, self.L, self.comp, self.active = order, L, comp, active
        self.p, self.nz = p, nz
        self.rows, self.N = rows, N
        self._holders: list[weakref.ref] = []

    @classmethod
    def empty_sets(cls, M: int, K: int, p: int, nz: int, like: Tensor) -> "RowFactors":
        """Factors of ``M`` empty active sets (identity blocks of width ``K``)."""
        dev = like.device
        return cls(torch.full((M, K), p, dtype=torch.long, device=dev),
                   torch.eye(K, dtype=like.dtype, device=dev).expand(M, K, K).clone(),
                   torch.zeros(M, dtype=torch.bool, device=dev), torch.zeros(M, p, dtype=torch.bool, device=dev), p, nz)

    def pad_of(self, comp: Tensor) -> Tensor:
        """``[M', 1]`` padding index of rows of each kind."""
        return torch.where(comp, self.p + 1 + self.nz, self.p)[:, None]

    @property
    def valid(self) -> Tensor:
        """``[M, K]``: entries of ``order`` that are rows or variables (not padding)."""
        return self.order != self.pad_of(self.comp)

    def hold(self, ctx: Any) -> None:
        """Register an autograd node's context ``ctx`` whose backward reads this factor (from the
        tensors it saved): while it may still run, writes copy first (see the module docstring)."""
        self._holders.append(weakref.ref(ctx))

    def _held(self) -> bool:
        alive = []
        for ref in self._holders:
            ctx = ref()
            if ctx is None:
                continue
            try:
                ctx.saved_tensors
            except RuntimeError:  # its backward ran and freed what it saved: done with the factor
                continue
            alive.append(ref)
        self._holders = alive
        return bool(alive)

    def patch(self, pos: Tensor, other: "RowFactors", sel: Tensor) -> None:
        """Write the factors of ``other``'s rows ``sel`` (bool ``[M']``) into the rows at positions
        ``pos`` ``[r]`` (in place unless held, see :meth:`hold`; K grows when they need more)."""
        if pos.numel() == 0:
            return
        order, L, comp = other.order[sel], other.L[sel], other.comp[sel]
        # the rows were factored with the width of a larger subset: cut their padding
        k = int((order != self.pad_of(comp)).sum(1).max()) if order.numel() else 0
        order, L = order[:, :k], L[:, :k, :k]
        M, K = self.order.shape
        if k > K or self._held():
            K_new = K if k <= K else k + self.SLACK
            grown = torch.eye(K_new, dtype=self.L.dtype, device=self.L.device).expand(M, K_new, K_new).clone()
            grown[:, :K, :K] = self.L
            order_new = self.order.new_empty((M, K_new))
            order_new[:] = self.pad_of(self.comp)
            order_new[:, :K] = self.order
            self.L, self.order, K = grown, order_new, K_new
            self.comp, self.active = self.comp.clone(), self.active.clone()
            self._holders = []  # the old buffers stay with their holders
        block = torch.eye(K, dtype=L.dtype, device=L.device).expand(pos.numel(), K, K).clone()
        block[:, :k, :k] = L
        self.L.index_copy_(0, pos, block)
        padded = order.new_empty((pos.numel(), K))
        padded[:] = self.pad_of(comp)
        padded[:, :k] = order
        self.order.index_copy_(0, pos, padded)
        self.comp.index_copy_(0, pos, comp)
        self.active.index_copy_(0, pos, other.active[sel])

    def compact(self) -> None:
        """Drop padding columns that no row uses any more (beyond the slack): every solve reads all K."""
        M, K = self.order.shape
        k = int(self.valid.sum(1).max()) if self.order.numel() else 0
        if K > k + 2 * self.SLACK:
            K_new = k + self.SLACK
            self.order, self.L = self.order[:, :K_new].contiguous(), self.L[:, :K_new, :K_new].contiguous()
            self._holders = []  # the old buffers stay with their holders

    def for_rows(self, todo: Tensor) -> "RowFactors":
        """The factors of the batch rows ``todo`` ``[M']``: these rows' where they were factored, an
        empty set (identity) for rows this factor does not cover. Shares the buffers when
        ``todo`` are this factor's own rows."""
        rows = self.rows
        if rows is not None and rows.numel() == todo.numel() and bool((rows == todo).all()):
            return self
        K = self.order.shape[1]
        if rows is None or rows.numel() == 0:
            out = RowFactors.empty_sets(todo.numel(), K, self.p, self.nz, self.L)
            out.rows, out.N = todo, self.N
            return out
        where = torch.full((self.N,), -1, dtype=torch.long, device=todo.device)
        where[rows] = torch.arange(rows.numel(), device=todo.device)
        pos = where[todo]
        new = pos < 0  # rows the previous call did not search: empty set, identity factor
        take = pos.clamp_min(0)
        order, L = self.order.index_select(0, take), self.L.index_select(0, take)
        comp, active = self.comp.index_select(0, take), self.active.index_select(0, take)
        if bool(new.any()):
            order[new], comp[new], active[new] = self.p, False, False
            L[new] = torch.eye(K, dtype=L.dtype, device=L.device)
        return RowFactors(order, L, comp, active, self.p, self.nz, todo, self.N)
