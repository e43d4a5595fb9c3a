"""``mpc_cvxpylayers``: the reference controller, a cvxpy problem differentiated by cvxpylayers."""

from __future__ import annotations

import warnings
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from tensordict.utils import NestedKey
from torch import Tensor

from robustgame.controllers._kkt import is_infeasible, polish
from robustgame.controllers.base import ControllerBase, SolverFallbackWarning
from robustgame.controllers.problem import MPCProblem, _rows
from robustgame.controllers.qp import DEFAULT_STATE_PENALTY, MPCQP
from robustgame.errors import InfeasibleProblemError, SolverFailedError
from robustgame.registry import register

__all__ = ["MPCCvxpyLayers", "SolverFallbackWarning", "DEFAULT_SOLVER_ARGS", "DEFAULT_DERIVATIVE_ARGS"]

#: diffcp arguments: Clarabel at tight tolerances and the dense (exact) derivative. With
#: cvxpylayers' defaults (SCS, or Clarabel with the iterative "lsqr" derivative) the
#: lane-change gradients were typically 6 % and up to 44 % wrong (on the benchmark's lane-change instances).
#: The derivative mode (``mode``) and ``n_jobs_backward`` are added only when a gradient is
#: needed, since diffcp's solve-only path passes unknown keys on to Clarabel's settings.
DEFAULT_SOLVER_ARGS: dict[str, Any] = {
    "solve_method": "Clarabel",
    "n_jobs_forward": 1,  # diffcp's thread pool gains nothing on a few shared cores
    "tol_gap_abs": 1e-11,
    "tol_gap_rel": 1e-11,
    "tol_feas": 1e-11,
    "tol_ktratio": 1e-9,
    "max_iter": 500,
}


#: diffcp arguments used only when differentiating.
DEFAULT_DERIVATIVE_ARGS: dict[str, Any] = {"mode": "dense", "n_jobs_backward": 1}


def _solver_errors() -> tuple[type[BaseException], ...]:
    import diffcp

    return (diffcp.SolverError, ValueError, RuntimeError, ArithmeticError, np.linalg.LinAlgError)


def _psd_sqrt(M: np.ndarray) -> np.ndarray:
    """L with ``L Lᵀ = M`` for a symmetric positive semidefinite M (eigen-decomposition)."""
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    return V * np.sqrt(np.clip(w, 0.0, None))


class _LayerCall(torch.autograd.Function):
    """cvxpylayers as one autograd node, so its backward runs with our warning filter and
    rows that failed (and were re-solved by the fallback) get no gradient from it."""

    @staticmethod
    def forward(ctx: Any, x0: Tensor, ref: Tensor, owner: "MPCCvxpyLayers", state: dict[str, Any]) -> Tensor:
        args = {**owner.solver_args, **owner.derivative_args}
        with torch.enable_grad():
            x0_c, ref_c = x0.detach().requires_grad_(True), ref.detach().requires_grad_(True)
            z, failed = owner._raw_rows(x0_c, ref_c, args)
        state["failed"] = failed
        ctx.graph = (z, x0_c, ref_c)
        ctx.state = state
        return z.detach()

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, grad_z: Tensor) -> tuple[Tensor | None, Tensor | None, None, None]:
        z, x0_c, ref_c = ctx.graph
        drop = torch.as_tensor(ctx.state["drop"]) | torch.as_tensor(ctx.state["failed"])
        grad_z = torch.where(drop[:, None], torch.zeros_like(grad_z), grad_z)
        if not z.requires_grad:  # every row failed
            return torch.zeros_like(x0_c), torch.zeros_like(ref_c), None, None
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"__array__ implementation", category=DeprecationWarning)
            g_x0, g_ref = torch.autograd.grad(z, (x0_c, ref_c), grad_z, allow_unused=True)
        g_x0 = torch.zeros_like(x0_c) if g_x0 is None else torch.where(drop[:, None], 0.0, g_x0)
        g_ref = torch.zeros_like(ref_c) if g_ref is None else torch.where(drop[:, None, None], 0.0, g_ref)
        return g_x0, g_ref, None, None


@register("controller", "mpc_cvxpylayers")
class MPCCvxpyLayers(ControllerBase):
    """The MPC problem as a DPP cvxpy problem (built once), solved and differentiated by cvxpylayers.

    Variables are the states x_0..x_F and controls u_0..u_{F-1} (the problem as written in
    :mod:`robustgame.controllers.problem`, not condensed); the parameters are x0 and the
    reference. diffcp hands the quadratic cost to Clarabel as second-order cones, whose
    solutions are accurate only to about the square root of the gap tolerance (we measured
    up to 2e-4 in u on the lane change even at 1e-11). So each row's point is then *polished*:
    starting from its tight rows, the exact active-set KKT point of the same problem is
    computed (:func:`robustgame.controllers._kkt.polish`). The polished controls are the
    forward value; the gradient is cvxpylayers' own (dense derivative), passed straight
    through. A row whose polish fails to certify an optimum within 1e-3 of the layer's point
    (or that is non-finite, or whose solve raised) counts as a solver failure. Failed rows are
    re-solved by ``mpc_qp`` (same problem, exact KKT gradient) with a
    :class:`SolverFallbackWarning` that counts them, unless ``fallback=False``, which raises.
    States are returned as the exact rollout of the controls. Float64 inside.

    After each solve ``last_info`` holds per-row ``fallback`` (bool) and ``raw_error`` (max
    |u_layer − u_polished|, NaN for fallback rows).

    Cost: about 3 ms (ARIMA) to 30 ms (lane change) per row, forward and backward, at every
    batch size (cvxpylayers loops over rows). Use it as the reference, ``mpc_qp`` or a
    batched controller for training.

    Args:
        problem, A, B, Q, R, horizon, u_min, u_max, x_min, x_max, Qf, C, E: the MPC problem, as for
            :class:`~robustgame.controllers.base.ControllerBase`.
        solver_args: diffcp arguments merged over :data:`DEFAULT_SOLVER_ARGS` (Clarabel
            settings such as ``max_iter`` go here too).
        derivative_args: diffcp arguments used only for a differentiable solve, merged over
            :data:`DEFAULT_DERIVATIVE_ARGS` (``mode="dense"``: the exact derivative).
        fallback: re-solve failed rows with ``mpc_qp`` (default ``True``).
        fallback_solver: the qpsolvers solver of the fallback (default ``"piqp"``).
        soft_state_bounds, state_penalty: as for ``mpc_qp`` (exact-penalty slacks; default hard).
        in_keys, out_keys: TensorDict keys.

    Raises:
        InfeasibleProblemError: hard state bounds that cannot be met (rows named).
        SolverFailedError: rows failed and ``fallback=False`` (rows named).
    """

    def __init__(
        self,
        problem: MPCProblem | Mapping[str, Any] | None = None,
        *,
        solver_args: dict[str, Any] | None = None,
        derivative_args: dict[str, Any] | None = None,
        fallback: bool = True,
        fallback_solver: str = "piqp",
        soft_state_bounds: bool = False,
        state_penalty: float = DEFAULT_STATE_PENALTY,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        **fields: Any,
    ) -> None:
        super().__init__(problem, in_keys=in_keys, out_keys=out_keys, **fields)
        from robustgame._optional import require

        cp = require("cvxpy", "the mpc_cvxpylayers controller")
        CvxpyLayer = require("cvxpylayers.torch", "the mpc_cvxpylayers controller").CvxpyLayer
        require("diffcp", "the mpc_cvxpylayers controller")

        self.soft_state_bounds = bool(soft_state_bounds)
        self.fallback = bool(fallback)
        # the same problem through mpc_qp: the fallback, and the condensed data for the checks
        self.reference_qp = MPCQP(
            self.problem, solver=fallback_solver, soft_state_bounds=soft_state_bounds, state_penalty=state_penalty,
        )
        self.state_penalty = self.reference_qp.state_penalty
        self.solver_args = {**DEFAULT_SOLVER_ARGS, **(solver_args or {})}
        self.derivative_args = {**DEFAULT_DERIVATIVE_ARGS, **(derivative_args or {})}

        p = self.problem
        n, m, q, F = p.n, p.m, p.q, p.horizon
        A_, B_, C_, E_ = (t.numpy() for t in (p.A, p.B, p.C, p.E))
        Lq, Lqf, Lr = (_psd_sqrt(t.numpy()) for t in (p.Q, p.Qf, p.R))
        u_min, u_max, x_min, x_max = (t.numpy() for t in (p.u_min, p.u_max, p.x_min, p.x_max))
        x0_par = cp.Parameter(n, name="x0")
        ref_par = cp.Parameter((F, q), name="reference")
        X = cp.Variable((F + 1, n), name="x")
        U = cp.Variable((F, m), name="u")
        err = X[1:] @ C_.T - ref_par  # row t-1 is C x_t − r_t
        cost = cp.sum_squares(err[F - 1 :] @ Lqf) + cp.sum_squares(U @ Lr)
        if F > 1:
            cost = cost + cp.sum_squares(err[: F - 1] @ Lq)
        cons = [X[0] == x0_par, X[1:] == X[:-1] @ A_.T + U @ B_.T + ref_par @ E_.T]
        for j in range(m):
            if np.isfinite(u_min[j]):
                cons.append(U[:, j] >= float(u_min[j]))
            if np.isfinite(u_max[j]):
                cons.append(U[:, j] <= float(u_max[j]))
        bounded = [j for j in range(n) if np.isfinite(x_min[j]) or np.isfinite(x_max[j])]
        variables = [X, U]
        if self.soft_state_bounds and bounded:
            # one slack per (time, channel), ordered like mpc_qp's (t-major, then channel)
            S = cp.Variable((F, len(bounded)), name="slack", nonneg=True)
            cost = cost + self.state_penalty * cp.sum(S)
            variables.append(S)
        for k, j in enumerate(bounded):
            s = S[:, k] if len(variables) == 3 else 0.0
            if np.isfinite(x_min[j]):
                cons.append(X[1:, j] >= float(x_min[j]) - s)
            if np.isfinite(x_max[j]):
                cons.append(X[1:, j] <= float(x_max[j]) + s)
        problem = cp.Problem(cp.Minimize(cost), cons)
        if not problem.is_dpp():  # pragma: no cover - the construction above is DPP by design
            raise RuntimeError("internal error: the MPC cvxpy problem is not DPP")
        self.cvxpy_problem = problem
        self.layer = CvxpyLayer(problem, parameters=[x0_par, ref_par], variables=variables)
        self._solver_errors = _solver_errors()
        self.last_info: dict[str, Tensor] = {}

    def _layer_rows(self, x0: Tensor, ref: Tensor) -> tuple[Tensor, np.ndarray, dict[str, Any]]:
        """cvxpylayers' z ``[N, nz]``, a failure mask, and the state its backward reads."""
        needs_grad = torch.is_grad_enabled() and (x0.requires_grad or ref.requires_grad)
        state: dict[str, Any] = {"drop": torch.zeros(x0.shape[0], dtype=torch.bool)}
        if not needs_grad:
            with torch.no_grad():
                z, failed = self._raw_rows(x0, ref, self.solver_args)
            return z, failed, state
        z = _LayerCall.apply(x0, ref, self, state)
        return z, state["failed"], state

    def _raw_rows(self, x0: Tensor, ref: Tensor, args: dict[str, Any]) -> tuple[Tensor, np.ndarray]:
        """Solve the batch; if it raises, retry the rows alone to find the failing ones."""
        N = x0.shape[0]
        try:
            return self._stack(self._call_layer(x0, ref, args)), np.zeros(N, bool)
        except self._solver_errors:
            pieces, failed = [], np.zeros(N, bool)
            for i in range(N):
                try:
                    pieces.append(self._stack(self._call_layer(x0[i : i + 1], ref[i : i + 1], args)))
                except self._solver_errors:
                    failed[i] = True
                    pieces.append(torch.full((1, self.reference_qp.shared.nz), float("nan"), dtype=torch.float64))
            return torch.cat(pieces, 0), failed

    def _call_layer(self, x0: Tensor, ref: Tensor, args: dict[str, Any]) -> tuple[Tensor, ...]:
        with warnings.catch_warnings():
            # cvxpylayers hands torch tensors to np.array(copy=False): noise, not a problem here
            warnings.filterwarnings("ignore", message=r"__array__ implementation", category=DeprecationWarning)
            return self.layer(x0, ref, solver_args=args)

    def _stack(self, out: tuple[Tensor, ...]) -> Tensor:
        """``[U; slack]`` flattened like mpc_qp's variables (t-major)."""
        N = out[1].shape[0]
        parts = [out[1].reshape(N, -1)]
        if len(out) == 3:
            parts.append(out[2].reshape(N, -1))
        return torch.cat(parts, 1)

    def _solve(self, x0: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
        p = self.problem
        dtype, N = x0.dtype, x0.shape[0]
        if N == 0:  # nothing to solve; cvxpylayers does not take an empty batch
            return self.reference_qp.solve_rows(x0, reference)
        x0_ = x0.to(torch.float64)
        ref_ = reference.to(torch.float64)
        ref_flat = ref_.flatten(1)
        z, failed, state = self._layer_rows(x0_, ref_)
        cq, nU = self.reference_qp.qp, self.reference_qp.qp.num_vars
        if cq.K is not None:  # the layer's controls as the condensed problem's decision vector
            z = torch.cat([cq.decision(x0_, ref_flat, z[:, :nU]), z[:, nU:]], 1)
        c, h = (t.detach().numpy() for t in self.reference_qp.qp_data(x0_, ref_flat))
        zn = z.detach().numpy()
        z_exact = np.array(zn)
        for i in np.flatnonzero(~failed):
            sol = polish(self.reference_qp.shared, c[i], h[i], zn[i])
            close = np.abs(sol.z - zn[i]).max() <= 1e-3 * (1.0 + np.abs(sol.z).max())
            if sol.polished and close:
                z_exact[i] = sol.z
            else:
                failed[i] = True
        bad = np.flatnonzero(failed)
        if bad.size:
            if not self.fallback:
                infeasible = [i for i in bad if is_infeasible(self.reference_qp.shared, h[i])]
                if infeasible:
                    raise InfeasibleProblemError(
                        f"mpc_cvxpylayers: the state bounds cannot be met with the control bounds for batch "
                        f"row(s) {_rows(torch.as_tensor(infeasible))}; relax the bounds or pass soft_state_bounds=True"
                    )
                raise SolverFailedError(
                    f"mpc_cvxpylayers: Clarabel (through cvxpylayers) failed for batch row(s) "
                    f"{_rows(torch.as_tensor(bad))}; turn fallback=True on or change solver_args"
                )
            warnings.warn(
                f"mpc_cvxpylayers: the solver failed for {bad.size} of {N} row(s); they were re-solved by "
                f"mpc_qp ({self.reference_qp.solver})",
                SolverFallbackWarning,
                stacklevel=3,
            )
            idx = torch.as_tensor(bad)
            state["drop"][idx] = True  # their gradient comes from the fallback alone
            x_fb, u_fb = self.reference_qp.solve_rows(x0_[idx], ref_[idx], row_ids=bad)
            z = z.index_copy(0, idx, torch.zeros(bad.size, z.shape[1], dtype=z.dtype))
            z_exact[bad] = 0.0
        # forward value: the exact active-set point; gradient: cvxpylayers' (straight through)
        U = z[:, :nU] + (torch.from_numpy(z_exact[:, :nU]) - z[:, :nU]).detach()
        if bad.size:
            U = U.index_copy(0, idx, cq.decision(x0_[idx], ref_flat[idx], u_fb.reshape(bad.size, nU)))
        raw = np.abs(zn[:, :nU] - z_exact[:, :nU]).max(1, initial=0.0)
        raw[bad] = np.nan
        self.last_info = {"fallback": torch.as_tensor(failed), "raw_error": torch.from_numpy(raw)}
        x = cq.states(x0_, ref_flat, U)
        U = cq.controls(x0_, ref_flat, U)
        return x.to(dtype), U.reshape(N, p.horizon, p.m).to(dtype)
