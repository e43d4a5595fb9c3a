"""``mpc_qp``: the constrained MPC through qpsolvers (PIQP by default), with the exact active-set backward."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import torch
from tensordict.utils import NestedKey
from torch import Tensor

from robustgame.controllers._condensed import CondensedQP
from robustgame.controllers._kkt import FAILED, INFEASIBLE, QPFunction, SharedQP
from robustgame.controllers._kkt import solve_rows as solve_qp_rows
from robustgame.controllers.base import ControllerBase
from robustgame.controllers.problem import MPCProblem, _rows
from robustgame.errors import ConfigError, InfeasibleProblemError, SolverFailedError
from robustgame.registry import register

__all__ = ["MPCQP", "DEFAULT_STATE_PENALTY"]

#: ρ of the soft state bounds, in the units of the MPC cost (per unit of violation).
DEFAULT_STATE_PENALTY = 1e4

# tight defaults: the polish makes the point exact, but it starts from the solver's active set
_DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {
    "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10},
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "osqp": {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iter": 100000, "polishing": True},
}


def soft_state_qp_layout(cqp: CondensedQP, soft: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The shared ``(P, G, feas_rows, num_slacks)`` of the condensed QP, with or without slacks.

    Hard: variables U; rows ``[G_u; G_x]``. Soft: variables ``[U; s]`` with one slack s_j ≥ 0
    per (time, state channel) that has a finite bound, shared by its upper and lower row;
    rows ``[G_u 0; G_x −M; 0 −I]`` (M maps a state row to its slack).
    """
    H, Gu, Gx = (t.numpy() for t in (cqp.H, cqp.G_u, cqp.G_x))
    nU = H.shape[0]
    if not soft or Gx.shape[0] == 0:
        G = np.vstack([Gu, Gx])
        feas = np.concatenate([np.zeros(Gu.shape[0], bool), np.ones(Gx.shape[0], bool)])
        return H, G, feas, 0
    channels, slack_of_row = np.unique(cqp.state_row_channel.numpy(), return_inverse=True)
    ns = channels.size
    M = np.zeros((Gx.shape[0], ns))
    M[np.arange(Gx.shape[0]), slack_of_row] = 1.0
    P = np.zeros((nU + ns, nU + ns))
    P[:nU, :nU] = H
    G = np.block([
        [Gu, np.zeros((Gu.shape[0], ns))],
        [Gx, -M],
        [np.zeros((ns, nU)), -np.eye(ns)],
    ])
    return P, G, np.zeros(G.shape[0], bool), ns


@register("controller", "mpc_qp")
class MPCQP(ControllerBase):
    """The MPC problem through any installed qpsolvers solver, differentiated implicitly.

    The problem is condensed to a QP in the stacked controls (one shared Hessian and
    constraint matrix; see :mod:`robustgame.controllers._condensed`). Each row is solved by
    ``solver`` and then polished to the exact active-set solution (:mod:`robustgame.controllers._kkt`).
    The gradient is that of the solution map of the polished point's active set, written in
    torch by the core that ``mpc_native`` uses (:meth:`NativeQP.solve_active
    <robustgame.controllers._native_qp.NativeQP.solve_active>`): exact and twice
    differentiable. Rows where that set does not reproduce the point (not seen in the tests)
    get the numpy KKT backward of :class:`~robustgame.controllers._kkt.QPFunction` instead.
    Computed in float64 row by row on the CPU; returned in the input dtype. With PIQP, its
    dense solver is set up once per batch and only c and h are updated per row (same
    settings as through qpsolvers, without the per-call set-up); other solvers go through
    ``qpsolvers.solve_problem``.

    Args:
        problem, A, B, Q, R, horizon, u_min, u_max, x_min, x_max, Qf, C, E: the MPC problem, as for
            :class:`~robustgame.controllers.base.ControllerBase`.
        solver: a name in ``qpsolvers.available_solvers`` (default ``"piqp"``).
        solver_options: keyword options for the solver, merged over tight defaults.
        soft_state_bounds: replace the hard state bounds by an exact penalty
            ``state_penalty · Σ_t Σ_j max(0, x_{t,j} − x_max_j, x_min_j − x_{t,j})`` (slack
            variables). Default ``False``: the hard bounds are the problem of :mod:`robustgame.controllers.problem`, and an
            infeasible row is an error that names it instead of a silently different plan. Turn
            it on for training with adversarial forecasts, which can push the state where no
            admissible control keeps it in the box. Whenever the hard problem is feasible and
            ``state_penalty`` exceeds its largest state-bound multiplier (in cost units), the soft
            problem has the same solution (exact penalty); then x0 may also lie outside the box.
        state_penalty: ρ of the soft bounds (default 1e4, cost units per unit of violation).
        in_keys, out_keys: TensorDict keys (ControllerBase).

    After each solve, ``last_info`` holds per-row tensors: ``num_active`` (active
    inequality rows), ``polished`` (the exact active-set polish converged) and ``slack``
    (the largest soft-bound violation; zeros when the bounds are hard).

    Raises:
        ConfigError: unknown solver or bad penalty.
        InfeasibleProblemError: hard state bounds that no admissible control meets (rows named).
        SolverFailedError: the solver failed on a feasible row (rows named).
    """

    def __init__(
        self,
        problem: MPCProblem | Mapping[str, Any] | None = None,
        *,
        solver: str = "piqp",
        solver_options: dict[str, Any] | None = None,
        soft_state_bounds: bool = False,
        state_penalty: float = DEFAULT_STATE_PENALTY,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        **fields: Any,
    ) -> None:
        super().__init__(problem, in_keys=in_keys, out_keys=out_keys, **fields)
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise ConfigError(
                f"qpsolvers solver {solver!r} is not installed; installed: {', '.join(qpsolvers.available_solvers)}"
            )
        if not (isinstance(state_penalty, (int, float)) and state_penalty > 0 and np.isfinite(state_penalty)):
            raise ConfigError(f"state_penalty must be a positive finite number, got {state_penalty!r}")
        self.soft_state_bounds = bool(soft_state_bounds)
        self.state_penalty = float(state_penalty)
        self.solver = solver
        self.qp = CondensedQP.build(self.problem)
        P, G, feas, ns = soft_state_qp_layout(self.qp, self.soft_state_bounds)
        self.num_slacks = ns
        self._num_bound_rows = self.qp.G_u.shape[0] + self.qp.G_x.shape[0]  # rows before the slack signs
        options = {**_DEFAULT_OPTIONS.get(solver, {}), **(solver_options or {})}
        self.shared = SharedQP(P, G, feas, solver=solver, solver_options=options)
        self.last_info: dict[str, Tensor] = {}
        self._core = None  # the torch active-set core of the backward, built on first use

    def qp_data(self, x0: Tensor, ref_flat: Tensor) -> tuple[Tensor, Tensor]:
        """The rows' ``(c [N, nz], h [N, p])`` in float64, differentiable in x0 and the reference."""
        cqp, N = self.qp, x0.shape[0]
        c = cqp.linear_term(x0, ref_flat)
        h_u = cqp.control_rhs(x0, ref_flat)
        h_x = cqp.state_rhs(x0, ref_flat)
        if self.num_slacks:
            # the condensed objective is half the MPC cost, so the penalty enters halved too
            c = torch.cat([c, torch.full((N, self.num_slacks), 0.5 * self.state_penalty, dtype=c.dtype)], 1)
            return c, torch.cat([h_u, h_x, torch.zeros(N, self.num_slacks, dtype=c.dtype)], 1)
        return c, torch.cat([h_u, h_x], 1)

    def _solve(self, x0: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
        return self.solve_rows(x0, reference)

    def _exact_map(self, x0: Tensor, ref: Tensor, zU: Tensor, c: Tensor, h: Tensor, sols: list) -> Tensor:
        """The polished solution ``zU`` ``[N, nz]`` as the value of the exact solution map of its active
        set, written in torch (the core ``mpc_native`` uses: twice differentiable). Rows where that
        set does not reproduce the point get the numpy KKT backward of :class:`QPFunction`."""
        if self._core is None:
            from robustgame.controllers._native_qp import NativeQP

            soft = self.state_penalty if self.soft_state_bounds else None
            self._core = NativeQP(self.problem, torch.float64, torch.device("cpu"), soft_penalty=soft)
        core = self._core
        g = core.linear_term(x0, ref)
        lo, hi = core.bounds(x0, ref)
        with torch.no_grad():
            aset, ok = core.active_set_of(g.detach(), lo.detach(), hi.detach(), zU)
        za, _, _, _ = core.solve_active(g, lo, hi, aset)
        out = za + (zU - za).detach()  # the polished value, the exact map's derivatives
        if not bool(ok.all()):
            bad = (~ok).nonzero().flatten()
            z_fb = QPFunction.apply(c[bad], h[bad], [sols[i] for i in bad.tolist()])
            out = out.index_copy(0, bad, z_fb[:, : zU.shape[1]])
        return out

    def solve_rows(
        self, x0: Tensor, reference: Tensor, row_ids: Sequence[int] | None = None
    ) -> tuple[Tensor, Tensor]:
        """:meth:`solve` without the input checks; ``row_ids`` are the rows' indices for messages."""
        p = self.problem
        dtype, N = x0.dtype, x0.shape[0]
        x0_ = x0.to(torch.float64)
        ref = reference.to(torch.float64).flatten(1)
        c, h = self.qp_data(x0_, ref)
        sols, status = solve_qp_rows(self.shared, c.detach().numpy(), h.detach().numpy())
        ids = np.arange(N) if row_ids is None else np.asarray(row_ids)
        for code, err, what in (
            (INFEASIBLE, InfeasibleProblemError, "the state bounds cannot be met with the control bounds"),
            (FAILED, SolverFailedError, f"qpsolvers solver {self.solver!r} failed"),
        ):
            bad = torch.as_tensor(ids[status == code])
            if bad.numel():
                hint = (
                    "; relax x_min/x_max or u_min/u_max, or pass soft_state_bounds=True"
                    if code == INFEASIBLE
                    else "; try another solver (solver=...) or looser solver_options"
                )
                raise err(f"mpc_qp: {what} for batch row(s) {_rows(bad)}{hint}")
        nU = self.qp.num_vars
        z = torch.from_numpy(np.stack([s.z for s in sols])) if sols else torch.zeros(0, self.shared.nz, dtype=torch.float64)
        zU = z[:, :nU]
        if N and torch.is_grad_enabled() and (x0_.requires_grad or ref.requires_grad):
            zU = self._exact_map(x0_, ref, zU, c, h, sols)
        U = self.qp.controls(x0_, ref, zU)
        x = self.qp.states(x0_, ref, zU)
        self.last_info = {
            "num_active": torch.tensor([int((s.active < self._num_bound_rows).sum()) for s in sols]),
            "polished": torch.tensor([s.polished for s in sols]),
            "slack": z[:, nU:].detach().amax(1) if self.num_slacks else torch.zeros(N, dtype=torch.float64),
        }
        return x.to(dtype), U.reshape(N, p.horizon, p.m).to(dtype)

