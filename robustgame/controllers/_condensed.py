"""The condensed form of the MPC problem: a QP in one stacked decision vector z alone.

With ``Rf = [r_1; ..; r_F]`` ``[F·q]``, the dynamics give the stacked states
``X = [x_1; ..; x_F] = Φ x0 + Γ z + Ψ Rf`` and the stacked controls
``U = [u_0; ..; u_{F-1}] = Mu z + Ux x0 + Ur Rf``, so the problem of
:mod:`robustgame.controllers.problem` is, up to a constant and a factor 2,

    minimise   ½ zᵀ H z + gᵀ z                 H = GcᵀQ̄Gc + MuᵀR̄Mu,  g = Gx x0 + Gr Rf
    subject to Gin z ≤ h                        h = h0 + Hx x0 + Hr Rf

with ``Gc = C̄Γ`` (C̄ = blkdiag(C), Q̄ = blkdiag(Q, .., Q, Qf), R̄ = blkdiag(R)). Only the
vectors g and h depend on the instance, linearly in (x0, Rf); H and Gin are shared by the
whole batch, which is what makes one factorisation serve every row.

**Conditioning.** Usually z = U (Mu = I, Ux = Ur = 0, Φ, Γ, Ψ of the open loop). With an
unstable A, Γ holds powers A^t and H's condition number grows like ‖A‖^{2F} (A = 2, F = 25:
about 1e15): every solver then returns a plan that is wrong in its first digits. When the
open-loop H has a condition number above :data:`CONDITION_LIMIT`, the predictions are
pre-stabilised instead: ``u_t = K x_t + v_t`` with the infinite-horizon LQR gain K of
(A, B, CᵀQC + εI, R), z = V, and Φ, Γ, Ψ those of the closed loop A + BK, which is stable,
so H stays well conditioned. It is the same problem (a change of variables), solved to the
same optimum. An :class:`IllConditionedWarning` remains when even that leaves H above the limit.

Inequality rows, in order: u ≤ u_max, −u ≤ −u_min (finite entries only, t-major), then
x ≤ x_max, −x ≤ −x_min (finite entries only, t = 1..F, t-major).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch
from torch import Tensor

from robustgame.controllers.problem import MPCProblem, prediction_matrices

__all__ = ["CondensedQP", "IllConditionedWarning", "CONDITION_LIMIT"]

#: condition number of H above which the predictions are pre-stabilised (and, if that does not
#: help, an :class:`IllConditionedWarning` is raised)
CONDITION_LIMIT = 1e8


class IllConditionedWarning(UserWarning):
    """The condensed Hessian is ill-conditioned: solutions may be inaccurate."""


def _cond(H: Tensor) -> float:
    w = torch.linalg.eigvalsh(H)
    return float(w[-1] / w[0]) if float(w[0]) > 0 else float("inf")


def _lqr_gain(A: Tensor, B: Tensor, Qx: Tensor, R: Tensor) -> Tensor | None:
    """The infinite-horizon LQR gain ``K`` ``[m, n]`` (u = K x), or ``None`` where there is none."""
    import numpy as np
    import scipy.linalg

    try:
        P = scipy.linalg.solve_discrete_are(A.numpy(), B.numpy(), Qx.numpy(), R.numpy())
    except (ValueError, np.linalg.LinAlgError):
        return None
    P = torch.from_numpy(P)
    K = -torch.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    if float(torch.linalg.eigvals(A + B @ K).abs().max()) >= 1.0:
        return None
    return K


@dataclass
class CondensedQP:
    """Float64 condensed matrices of an :class:`MPCProblem` (see the module docstring)."""

    problem: MPCProblem
    Phi: Tensor  # [F·n, n]
    Gamma: Tensor  # [F·n, nz]
    Psi: Tensor  # [F·n, F·q]
    H: Tensor  # [nz, nz]
    Gx: Tensor  # [nz, n]
    Gr: Tensor  # [nz, F·q]
    G_u: Tensor  # [p_u, nz] control-bound rows
    h_u: Tensor  # [p_u] constant part of their right-hand side
    G_x: Tensor  # [p_x, nz] state-bound rows
    h_x0: Tensor  # [p_x] constant part of the state-bound right-hand side
    S_x: Tensor  # [p_x, F·n] ±1 selector: state-bound row j reads S_x[j] · X
    state_row_channel: Tensor  # [p_x] index into X (t-major) of each state-bound row
    K: Tensor | None = None  # [m, n] pre-stabilising gain (None: z = U)
    Mu: Tensor | None = None  # [F·m, nz]   U = Mu z + Ux x0 + Ur Rf (only with K)
    Ux: Tensor | None = None  # [F·m, n]
    Ur: Tensor | None = None  # [F·m, F·q]
    S_u: Tensor | None = None  # [p_u, F·m] ±1 selector of the control-bound rows (only with K)

    @classmethod
    def build(cls, problem: MPCProblem) -> "CondensedQP":
        p = problem.to(dtype=torch.float64)
        open_loop = cls._build(p, None)
        c = _cond(open_loop.H)
        if c <= CONDITION_LIMIT:
            return open_loop
        Qx = p.C.T @ p.Q @ p.C
        K = _lqr_gain(p.A, p.B, Qx + 1e-6 * (1.0 + float(Qx.diagonal().max())) * torch.eye(p.n, dtype=torch.float64), p.R)
        out = open_loop if K is None else cls._build(p, K)
        c = c if K is None else _cond(out.H)
        if c > CONDITION_LIMIT:
            warnings.warn(
                f"the condensed MPC problem is ill-conditioned (condition number {c:.2g} > {CONDITION_LIMIT:.0e}"
                f"{'' if K is None else ', even pre-stabilised'}): solutions may be inaccurate; shorten the "
                f"horizon or rescale the states", IllConditionedWarning, stacklevel=4)
        return out

    @classmethod
    def _build(cls, p: MPCProblem, K: Tensor | None) -> "CondensedQP":
        n, m, q, F = p.n, p.m, p.q, p.horizon
        A, B, E = p.A, p.B, p.E
        # z_k and r_{k+1} act on x_{k+1} through B and E, then through the (closed) loop Acl^{t-1-k}
        Phi, Gamma, Psi = prediction_matrices(A if K is None else A + B @ K, B, E, F)
        Cbar = torch.block_diag(*([p.C] * F))
        Qbar = torch.block_diag(*([p.Q] * (F - 1) + [p.Qf]))
        Rbar = torch.block_diag(*([p.R] * F))
        Gc = Cbar @ Gamma
        eye_u = torch.eye(F * m, dtype=torch.float64)
        if K is None:
            H = Gc.T @ Qbar @ Gc + Rbar
            Gx = Gc.T @ Qbar @ Cbar @ Phi
            Gr = Gc.T @ Qbar @ (Cbar @ Psi - torch.eye(F * q, dtype=torch.float64))
            Mu = Ux = Ur = None
        else:
            # u_t = K x_t + v_t with x_0 = x0 and x_t (t ≥ 1) the block t-1 of X
            Kbar = torch.block_diag(*([K] * F))  # [F·m, F·n]
            shift = torch.zeros(F * n, F * n, dtype=torch.float64)  # X -> [x_0 = 0; x_1; ..; x_{F-1}]
            shift[n:, : (F - 1) * n] = torch.eye((F - 1) * n, dtype=torch.float64)
            Mu = eye_u + Kbar @ shift @ Gamma
            first = torch.zeros(F * n, n, dtype=torch.float64)
            first[:n] = torch.eye(n, dtype=torch.float64)
            Ux = Kbar @ (first + shift @ Phi)
            Ur = Kbar @ shift @ Psi
            H = Gc.T @ Qbar @ Gc + Mu.T @ Rbar @ Mu
            Gx = Gc.T @ Qbar @ Cbar @ Phi + Mu.T @ Rbar @ Ux
            Gr = Gc.T @ Qbar @ (Cbar @ Psi - torch.eye(F * q, dtype=torch.float64)) + Mu.T @ Rbar @ Ur
        H = 0.5 * (H + H.T)

        umax, umin = p.u_max.repeat(F), p.u_min.repeat(F)
        up, lo = torch.isfinite(umax), torch.isfinite(umin)
        S_u = torch.cat([eye_u[up], -eye_u[lo]], 0)
        G_u = S_u if Mu is None else S_u @ Mu
        h_u = torch.cat([umax[up], -umin[lo]], 0)

        eye_x = torch.eye(F * n, dtype=torch.float64)
        xmax, xmin = p.x_max.repeat(F), p.x_min.repeat(F)
        up, lo = torch.isfinite(xmax), torch.isfinite(xmin)
        S_x = torch.cat([eye_x[up], -eye_x[lo]], 0)
        h_x0 = torch.cat([xmax[up], -xmin[lo]], 0)
        idx = torch.arange(F * n)
        state_row_channel = torch.cat([idx[up], idx[lo]], 0)
        return cls(p, Phi, Gamma, Psi, H, Gx, Gr, G_u, h_u, S_x @ Gamma, h_x0, S_x, state_row_channel,
                   K, Mu, Ux, Ur, None if K is None else S_u)

    # -- sizes ---------------------------------------------------------------------
    @property
    def num_vars(self) -> int:
        return self.H.shape[0]

    @property
    def num_state_rows(self) -> int:
        return self.G_x.shape[0]

    # -- instance data (differentiable in x0 and the reference) ------------------------
    def linear_term(self, x0: Tensor, ref_flat: Tensor) -> Tensor:
        """g ``[N, nz]`` from x0 ``[N, n]`` and the flattened reference ``[N, F·q]``."""
        return x0 @ self.Gx.T + ref_flat @ self.Gr.T

    def free_states(self, x0: Tensor, ref_flat: Tensor) -> Tensor:
        """``Φ x0 + Ψ Rf`` ``[N, F·n]``: the stacked states reached with z = 0."""
        return x0 @ self.Phi.T + ref_flat @ self.Psi.T

    def control_rhs(self, x0: Tensor, ref_flat: Tensor) -> Tensor:
        """Right-hand side ``[N, p_u]`` of the control-bound rows ``G_u z ≤ h``."""
        if self.K is None:
            return self.h_u.expand(x0.shape[0], -1)
        return self.h_u - (x0 @ self.Ux.T + ref_flat @ self.Ur.T) @ self.S_u.T

    def state_rhs(self, x0: Tensor, ref_flat: Tensor) -> Tensor:
        """Right-hand side ``[N, p_x]`` of the state-bound rows ``G_x z ≤ h``."""
        return self.h_x0 - self.free_states(x0, ref_flat) @ self.S_x.T

    def controls(self, x0: Tensor, ref_flat: Tensor, z: Tensor) -> Tensor:
        """Stacked controls U ``[N, F·m]`` of the decision vector z ``[N, nz]`` (U = z without K)."""
        if self.K is None:
            return z
        return z @ self.Mu.T + x0 @ self.Ux.T + ref_flat @ self.Ur.T

    def decision(self, x0: Tensor, ref_flat: Tensor, U: Tensor) -> Tensor:
        """The decision vector z ``[N, nz]`` of the stacked controls U ``[N, F·m]`` (inverse of :meth:`controls`)."""
        if self.K is None:
            return U
        # Mu is unit lower block-triangular (v_t = u_t − K x_t): a triangular solve
        rhs = U - x0 @ self.Ux.T - ref_flat @ self.Ur.T
        return torch.linalg.solve_triangular(self.Mu, rhs.T, upper=False).T

    def states(self, x0: Tensor, ref_flat: Tensor, z: Tensor) -> Tensor:
        """Planned states ``[N, F+1, n]`` (``x[:, 0] = x0``) reached with the decision vector z ``[N, nz]``."""
        p = self.problem
        X = self.free_states(x0, ref_flat) + z @ self.Gamma.T
        return torch.cat([x0.unsqueeze(1), X.reshape(-1, p.horizon, p.n)], 1)
