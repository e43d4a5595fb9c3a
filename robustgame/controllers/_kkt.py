"""A batch of QPs with shared matrices, solved row by row, differentiated through the KKT system.

Every row i solves ``min ½ zᵀPz + c_iᵀz  s.t.  G z ≤ h_i`` with P ``[nz, nz]`` (positive
semidefinite) and G ``[p, nz]`` shared. The forward pass calls a qpsolvers solver, then
*polishes*: on the active set 𝒜 (rows with a positive multiplier) it solves the
equality-constrained KKT system

    K [z; λ_𝒜] = [−c; h_𝒜],      K = [[P, G_𝒜ᵀ], [G_𝒜, 0]]

and repairs 𝒜 (add violated rows, drop negative multipliers) until the point is primal and
dual feasible. The polished point is the exact solution (to rounding), not the solver's
approximation, so solutions agree across solvers and the gradient below is exact.

Backward (implicit differentiation): the solution is locally ``[z; λ_𝒜] = K⁻¹[−c; h_𝒜]``,
so for an upstream gradient v = ∂L/∂z, solving ``K [w; ζ] = [v; 0]`` (K is symmetric) gives
``∂L/∂c = −w``, ``∂L/∂h_𝒜 = ζ`` and ``∂L/∂h_j = 0`` off the active set. Where the active
set is degenerate (a tight row with zero multiplier) the map is not differentiable; this
returns the one-sided gradient that keeps such rows inactive.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
import torch
from torch import Tensor

__all__ = ["SharedQP", "RowSolution", "polish", "is_infeasible", "solve_rows", "QPFunction", "OK", "INFEASIBLE", "FAILED"]

OK, INFEASIBLE, FAILED = 0, 1, 2


@dataclass
class SharedQP:
    """The shared data of the batch: P ``[nz, nz]``, G ``[p, nz]`` (float64 numpy).

    ``feas_rows`` marks the rows that can make a row infeasible (state bounds); the others
    (control boxes, slack signs) are always satisfiable on their own.
    """

    P: np.ndarray
    G: np.ndarray
    feas_rows: np.ndarray
    solver: str = "piqp"
    solver_options: dict[str, Any] = field(default_factory=dict)
    polish_iters: int = 25

    @property
    def nz(self) -> int:
        return self.P.shape[0]

    @property
    def p(self) -> int:
        return self.G.shape[0]


@dataclass
class RowSolution:
    """One row's solution: z, multipliers λ ``[p]``, the active set, the factorised K."""

    z: np.ndarray
    lam: np.ndarray
    active: np.ndarray
    lu: Any  # scipy lu_factor output, or None when K is singular
    K: np.ndarray
    polished: bool


def _kkt_matrix(qp: SharedQP, active: np.ndarray) -> np.ndarray:
    GA = qp.G[active]
    k = GA.shape[0]
    return np.block([[qp.P, GA.T], [GA, np.zeros((k, k))]])


def _independent(G: np.ndarray, active: np.ndarray) -> np.ndarray:
    """A maximal linearly independent subset of the rows ``G[active]`` (QR with pivoting).

    Where several tight rows are linearly dependent (LICQ fails: e.g. every acceleration
    up to t at its bound and the speed at t+1 at its bound too), K is singular; dropping the
    dependent rows leaves the same solution and a unique multiplier and adjoint.
    """
    if active.size == 0:
        return active
    _, R, piv = scipy.linalg.qr(G[active].T, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    rank = int((d > 1e-10 * max(d.max(initial=0.0), 1.0)).sum())
    return np.sort(active[piv[:rank]])


def _factor(K: np.ndarray) -> Any:
    with warnings.catch_warnings():  # singularity is detected below, not warned about
        warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
        lu, piv = scipy.linalg.lu_factor(K, check_finite=False)
    d = np.abs(np.diag(lu))
    if d.size and d.min() <= 1e-12 * max(d.max(), 1.0):
        return None  # singular (degenerate active set or singular P on the free set)
    return lu, piv


def _kkt_solve(K: np.ndarray, lu: Any, rhs: np.ndarray) -> np.ndarray:
    if lu is not None:
        return scipy.linalg.lu_solve(lu, rhs, check_finite=False)
    return np.linalg.lstsq(K, rhs, rcond=None)[0]


def polish(
    qp: SharedQP, c: np.ndarray, h: np.ndarray, z0: np.ndarray, lam0: np.ndarray | None = None, tight_tol: float = 1e-5
) -> RowSolution:
    """Exact active-set solution started from a solver's point (see the module docstring).

    The first guess of the active set is the rows with multiplier ``lam0 > 1e-7·scale``, or,
    without multipliers, the rows within ``tight_tol·scale`` of tight at z0. If the repair
    does not converge, the result is z0 with ``polished=False``.
    """
    h_scale = 1.0 + float(np.abs(h).max(initial=0.0))
    tol_p = 1e-9 * (h_scale + float(np.abs(z0).max(initial=0.0)))
    if lam0 is None:
        active = np.flatnonzero(h - qp.G @ z0 <= tight_tol * h_scale)
        lam0 = np.zeros(qp.p)
        tol_lam = 1e-9 * (1.0 + float(np.abs(c).max(initial=0.0)))
    else:
        tol_lam = 1e-7 * (1.0 + float(np.abs(lam0).max(initial=0.0)))
        active = np.flatnonzero(lam0 > tol_lam)
    seen: set[bytes] = set()
    for _ in range(qp.polish_iters):
        key = active.tobytes()
        if key in seen:
            break  # cycling between active sets: stop and keep the solver's point
        seen.add(key)
        K = _kkt_matrix(qp, active)
        lu = _factor(K)
        if lu is None:
            active = _independent(qp.G, active)
            K = _kkt_matrix(qp, active)
            lu = _factor(K)
        sol = _kkt_solve(K, lu, np.concatenate([-c, h[active]]))
        z, lam_a = sol[: qp.nz], sol[qp.nz :]
        viol = qp.G @ z - h
        violated = np.flatnonzero(viol > tol_p)
        negative = lam_a < -tol_lam * 1e-2
        if violated.size == 0 and not negative.any():
            lam = np.zeros(qp.p)
            lam[active] = np.maximum(lam_a, 0.0)
            return RowSolution(z, lam, active, lu, K, True)
        active = np.union1d(active[~negative], violated)
    active = np.flatnonzero(lam0 > tol_lam)
    K = _kkt_matrix(qp, active)
    return RowSolution(z0, np.maximum(lam0, 0.0), active, _factor(K), K, False)


def is_infeasible(qp: SharedQP, h: np.ndarray) -> bool:
    """Whether ``G z ≤ h`` has no solution (an LP with elastic state rows)."""
    from scipy.optimize import linprog

    soft = qp.feas_rows
    k = int(soft.sum())
    if k == 0:
        return False
    # min Σ t  s.t.  G z − E t ≤ h, t ≥ 0, with t on the state-bound rows only
    E = np.zeros((qp.p, k))
    E[np.flatnonzero(soft), np.arange(k)] = 1.0
    A_ub = np.hstack([qp.G, -E])
    cost = np.concatenate([np.zeros(qp.nz), np.ones(k)])
    bounds = [(None, None)] * qp.nz + [(0, None)] * k
    res = linprog(cost, A_ub=A_ub, b_ub=h, bounds=bounds, method="highs")
    if res.status != 0:
        return False  # undecided: report a solver failure instead
    return bool(res.fun > 1e-7 * (1.0 + float(np.abs(h).max(initial=0.0))))


def _piqp_rows(qp: SharedQP, c: np.ndarray, h: np.ndarray) -> list[tuple[bool, np.ndarray, np.ndarray]] | None:
    """PIQP's dense solver set up once for the batch and updated per row (P and G are shared).

    The same solver and settings qpsolvers would use, without its per-call set-up; ``None``
    if this PIQP build lacks the interface (then qpsolvers is used).
    """
    try:
        import piqp

        solver = piqp.DenseSolver()
        for key, value in qp.solver_options.items():
            setattr(solver.settings, key, value)
        P = np.asfortranarray(qp.P)
        G = np.asfortranarray(qp.G)
        empty = np.zeros((0, qp.nz), order="F")
        solver.setup(P, c[0], empty, np.zeros(0), G, None, h[0], None, None)
    except Exception:  # noqa: BLE001 - an older or different PIQP: go through qpsolvers
        return None
    out = []
    for i in range(c.shape[0]):
        try:
            if i:
                solver.update(c=c[i], h_u=h[i])
            status = solver.solve()
            x = np.array(solver.result.x)
            out.append((status == piqp.PIQP_SOLVED and bool(np.isfinite(x).all()), x, np.array(solver.result.z_u)))
        except Exception:  # noqa: BLE001 - a failure of this row, handled by the caller
            out.append((False, np.zeros(qp.nz), np.zeros(qp.p)))
    return out


def solve_rows(qp: SharedQP, c: np.ndarray, h: np.ndarray) -> tuple[list[RowSolution | None], np.ndarray]:
    """Solve every row; returns the solutions and a status per row (OK, INFEASIBLE, FAILED)."""
    from qpsolvers import Problem, solve_problem

    import qpsolvers

    N = c.shape[0]
    status = np.full(N, OK)
    P, G = qp.P, qp.G
    if qp.solver not in qpsolvers.dense_solvers:  # hand sparse-only solvers what they take
        import scipy.sparse

        P, G = scipy.sparse.csc_matrix(P), scipy.sparse.csc_matrix(G)
    sols: list[RowSolution | None] = []
    direct = _piqp_rows(qp, c, h) if qp.solver == "piqp" and qp.p > 0 else None
    for i in range(N):
        if qp.p == 0:
            K = qp.P
            lu = _factor(K)
            z = _kkt_solve(K, lu, -c[i])
            sols.append(RowSolution(z, np.zeros(0), np.zeros(0, dtype=np.int64), lu, K, True))
            continue
        if direct is not None:
            found, x_i, lam = direct[i]
        else:
            try:
                res = solve_problem(Problem(P, c[i], G, h[i]), solver=qp.solver, **qp.solver_options)
                found = bool(res.found) and res.x is not None and np.isfinite(res.x).all()
                x_i = res.x
                lam = res.z if res.z is not None else np.zeros(qp.p)
            except Exception:  # a solver crash is a failure of this row, handled below
                found = False
        if found:
            sol = polish(qp, c[i], h[i], np.asarray(x_i, dtype=np.float64), np.asarray(lam, dtype=np.float64))
            viol = float((qp.G @ sol.z - h[i]).max())
            if sol.polished or viol <= 1e-6 * (1.0 + float(np.abs(h[i]).max())):
                sols.append(sol)
                continue
        sols.append(None)
        status[i] = INFEASIBLE if is_infeasible(qp, h[i]) else FAILED
    return sols, status


class QPFunction(torch.autograd.Function):
    """``z = QPFunction.apply(c [N, nz], h [N, p], solutions)``: the rows' solutions, differentiable.

    ``solutions`` are the :class:`RowSolution` of :func:`solve_rows` for these (c, h); the
    forward only packs them, so the caller can inspect the statuses before building the graph.
    """

    @staticmethod
    def forward(ctx: Any, c: Tensor, h: Tensor, solutions: list[RowSolution]) -> Tensor:
        ctx.solutions = solutions
        ctx.p = h.shape[1]
        z = np.stack([s.z for s in solutions]) if solutions else np.zeros((0, c.shape[1]))
        return torch.from_numpy(z).to(c)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, grad_z: Tensor) -> tuple[Tensor, Tensor, None]:
        v = grad_z.detach().to(torch.float64).cpu().numpy()
        N, nz = v.shape
        dc = np.zeros((N, nz))
        dh = np.zeros((N, ctx.p))
        for i, s in enumerate(ctx.solutions):
            k = s.active.size
            sol = _kkt_solve(s.K, s.lu, np.concatenate([v[i], np.zeros(k)]))
            dc[i] = -sol[:nz]
            dh[i, s.active] = sol[nz:]
        return torch.from_numpy(dc).to(grad_z), torch.from_numpy(dh).to(grad_z), None
