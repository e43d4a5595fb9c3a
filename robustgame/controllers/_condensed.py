"""The condensed form of the MPC problem: a QP in the stacked controls U alone.

With ``U = [u_0; ..; u_{F-1}]`` ``[F·m]`` and ``Rf = [r_1; ..; r_F]`` ``[F·q]``, the dynamics give
the stacked states ``X = [x_1; ..; x_F] = Φ x0 + Γ U + Ψ Rf``, so the problem of
:mod:`robustgame.controllers.problem` is, up to a constant and a factor 2,

    minimise   ½ Uᵀ H U + gᵀ U              H = GcᵀQ̄Gc + R̄,  g = Gx x0 + Gr Rf
    subject to Gin U ≤ h                     h = h0 + Hx x0 + Hr Rf

with ``Gc = C̄Γ`` (C̄ = blkdiag(C), Q̄ = blkdiag(Q, .., Q, Qf), R̄ = blkdiag(R)). Only the
vectors g and h depend on the instance, linearly in (x0, Rf); H and Gin are shared by the
whole batch, which is what makes one factorisation serve every row.

Inequality rows, in order: u ≤ u_max, −u ≤ −u_min (finite entries only, t-major), then
x ≤ x_max, −x ≤ −x_min (finite entries only, t = 1..F, t-major).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from robustgame.controllers.problem import MPCProblem

__all__ = ["CondensedQP"]


@dataclass
class CondensedQP:
    """Float64 condensed matrices of an :class:`MPCProblem` (see the module docstring)."""

    problem: MPCProblem
    Phi: Tensor  # [F·n, n]
    Gamma: Tensor  # [F·n, F·m]
    Psi: Tensor  # [F·n, F·q]
    H: Tensor  # [F·m, F·m]
    Gx: Tensor  # [F·m, n]
    Gr: Tensor  # [F·m, F·q]
    G_u: Tensor  # [p_u, F·m] control-bound rows
    h_u: Tensor  # [p_u]
    G_x: Tensor  # [p_x, F·m] state-bound rows
    h_x0: Tensor  # [p_x] constant part of the state-bound right-hand side
    S_x: Tensor  # [p_x, F·n] ±1 selector: state-bound row j reads S_x[j] · X
    state_row_channel: Tensor  # [p_x] index into X (t-major) of each state-bound row

    @classmethod
    def build(cls, problem: MPCProblem) -> "CondensedQP":
        p = problem.to(dtype=torch.float64)
        n, m, q, F = p.n, p.m, p.q, p.horizon
        A, B, E = p.A, p.B, p.E
        powers = [torch.eye(n, dtype=torch.float64)]
        for _ in range(F):
            powers.append(A @ powers[-1])
        Phi = torch.cat(powers[1:], 0)
        Gamma = torch.zeros(F * n, F * m, dtype=torch.float64)
        Psi = torch.zeros(F * n, F * q, dtype=torch.float64)
        for t in range(1, F + 1):  # block row of x_t
            for k in range(t):  # u_k and r_{k+1} act on x_{k+1}, then A^{t-1-k}
                Gamma[(t - 1) * n : t * n, k * m : (k + 1) * m] = powers[t - 1 - k] @ B
                Psi[(t - 1) * n : t * n, k * q : (k + 1) * q] = powers[t - 1 - k] @ E
        Cbar = torch.block_diag(*([p.C] * F))
        Qbar = torch.block_diag(*([p.Q] * (F - 1) + [p.Qf]))
        Rbar = torch.block_diag(*([p.R] * F))
        Gc = Cbar @ Gamma
        H = Gc.T @ Qbar @ Gc + Rbar
        H = 0.5 * (H + H.T)
        Gx = Gc.T @ Qbar @ Cbar @ Phi
        Gr = Gc.T @ Qbar @ (Cbar @ Psi - torch.eye(F * q, dtype=torch.float64))

        eye_u = torch.eye(F * m, dtype=torch.float64)
        umax, umin = p.u_max.repeat(F), p.u_min.repeat(F)
        up, lo = torch.isfinite(umax), torch.isfinite(umin)
        G_u = torch.cat([eye_u[up], -eye_u[lo]], 0)
        h_u = torch.cat([umax[up], -umin[lo]], 0)

        eye_x = torch.eye(F * n, dtype=torch.float64)
        xmax, xmin = p.x_max.repeat(F), p.x_min.repeat(F)
        up, lo = torch.isfinite(xmax), torch.isfinite(xmin)
        S_x = torch.cat([eye_x[up], -eye_x[lo]], 0)
        h_x0 = torch.cat([xmax[up], -xmin[lo]], 0)
        idx = torch.arange(F * n)
        state_row_channel = torch.cat([idx[up], idx[lo]], 0)
        return cls(p, Phi, Gamma, Psi, H, Gx, Gr, G_u, h_u, S_x @ Gamma, h_x0, S_x, state_row_channel)

    # -- sizes ---------------------------------------------------------------------
    @property
    def num_vars(self) -> int:
        return self.H.shape[0]

    @property
    def num_state_rows(self) -> int:
        return self.G_x.shape[0]

    # -- instance data (differentiable in x0 and the reference) ------------------------
    def linear_term(self, x0: Tensor, ref_flat: Tensor) -> Tensor:
        """g ``[N, F·m]`` from x0 ``[N, n]`` and the flattened reference ``[N, F·q]``."""
        return x0 @ self.Gx.T + ref_flat @ self.Gr.T

    def free_states(self, x0: Tensor, ref_flat: Tensor) -> Tensor:
        """``Φ x0 + Ψ Rf`` ``[N, F·n]``: the stacked states reached with U = 0."""
        return x0 @ self.Phi.T + ref_flat @ self.Psi.T

    def state_rhs(self, x0: Tensor, ref_flat: Tensor) -> Tensor:
        """Right-hand side ``[N, p_x]`` of the state-bound rows ``G_x U ≤ h``."""
        return self.h_x0 - self.free_states(x0, ref_flat) @ self.S_x.T

    def states(self, x0: Tensor, ref_flat: Tensor, U: Tensor) -> Tensor:
        """Planned states ``[N, F+1, n]`` (``x[:, 0] = x0``) reached with controls U ``[N, F·m]``."""
        p = self.problem
        X = self.free_states(x0, ref_flat) + U @ self.Gamma.T
        return torch.cat([x0.unsqueeze(1), X.reshape(-1, p.horizon, p.n)], 1)
