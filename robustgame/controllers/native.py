"""``mpc_native``: the constrained MPC solved exactly in batched torch, twice differentiable.

See :class:`NativeMPC`; the solver itself is in :mod:`robustgame.controllers._native_qp`.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Sequence

import torch
from tensordict.utils import NestedKey
from torch import Tensor

from robustgame.controllers._native_qp import ActiveSet, NativeQP, SolveStats
from robustgame.controllers.base import ControllerBase
from robustgame.controllers.problem import MatrixLike, _rows
from robustgame.controllers.qp import DEFAULT_STATE_PENALTY
from robustgame.errors import InfeasibleProblemError, InvalidInputError, SolverFailedError
from robustgame.registry import register

__all__ = ["NativeMPC"]

_DTYPES = {"float64": torch.float64, "float32": torch.float32, "input": None}


@register("controller", "mpc_native")
class NativeMPC(ControllerBase):
    """The MPC problem of :mod:`robustgame.controllers.problem`, solved exactly for a whole batch.

    Index convention (SPEC §1): given x_0 and a reference r_1..r_F (``reference[:, t-1] = r_t``),
    minimise Σ_{t=1..F} (C x_t − r_t)ᵀQ(C x_t − r_t) (Q_F at t = F) + Σ_{t=0..F−1} u_tᵀRu_t subject
    to x_{t+1} = A x_t + B u_t + E r_{t+1}, u_min ≤ u_t ≤ u_max (t = 0..F−1) and
    x_min ≤ x_t ≤ x_max (t = 1..F). Returns x ``[N, F+1, n]`` (``x[:, 0] = x0``) and u ``[N, F, m]``.

    **Method.** The QP is condensed over the stacked controls; its Hessian and constraint rows
    are the same for every batch row, so they are factored once (per dtype and device) and
    cached. An active set is found with batched tensor iterations under ``no_grad`` — the
    previous call's active set when ``warm_start`` and the batch size match, else a short ADMM
    run — and made exact by primal-dual active-set iterations, each of which solves the
    equality-constrained KKT system of the current active set exactly (a Cholesky factor per
    row of a gathered block of the shared dual Hessian). Rows that do not converge get a long
    ADMM run and more active-set iterations; rows that still fail raise. There is no Python
    loop over instances.

    **Exactness.** Every returned row satisfies its KKT conditions — primal feasibility,
    multiplier signs, complementarity and stationarity, of the condensed QP — to ``kkt_tol``
    relative to ``1 + max|bound|`` (bounds) and ``1 + max|g|`` (multipliers, stationarity);
    default ``kkt_tol`` is 1e-9 when computing in float64 and 1e-4 in float32. The solution
    is the exact solution of the KKT system of its active set, so in float64 it is accurate
    to about 1e-12 relative; float32 inputs are computed in float64 by default and returned
    as float32.

    **Gradients.** With the active set fixed, the solution is an affine function of
    (x0, reference): ``z = −H⁻¹(g + A_𝒜ᵀ y_𝒜)``, ``y_𝒜 = −S⁻¹(b_𝒜 + A_𝒜H⁻¹g)``. That final solve is
    done again with autograd on (gathers, a Cholesky solve with a constant factor, matrix
    products), so gradients come from the optimality conditions, not from unrolled
    iterations, and they are themselves differentiable (``create_graph=True``): Hessian-vector
    products of any cost that contains the controller are exact. Within a region of constant
    active set the map is affine, so its own second derivative is zero; curvature comes from
    what surrounds it.

    **Where the active set changes** the solution map is continuous and piecewise affine but
    not differentiable; the gradient returned is that of the identified active set, which is
    a one-sided derivative (the derivative along directions that keep that set optimal).
    Rows with weakly active bounds (zero multiplier) are counted as inactive. When two
    parallel bounds coincide (e.g. ``|x_1| ≤ x̄`` and ``|u_0| ≤ ū`` in a scalar system with
    ``x0 + ū = x̄``), the bound of the control is the one kept.

    **Devices and cost.** Everything runs on the inputs' device (CPU or CUDA); each iteration
    reads a few scalars back to the host (batch-wide maxima and "all converged?" flags). Per
    batch, the work is a handful of small matrix products per ADMM iteration, and per
    active-set iteration one gather, one batched Cholesky factorisation of blocks of size
    ``k`` (the largest number of active bounds in the batch) and one solve, on the rows that
    have not converged yet; no batched LU is ever used. The controller keeps scratch buffers
    and the last active set: use one instance per thread.

    Args:
        A, B, Q, R, horizon, u_min, u_max, x_min, x_max, Qf, C, E: see
            :class:`~robustgame.controllers.base.ControllerBase`.
        compute_dtype: ``"float64"`` (default), ``"float32"`` or ``"input"`` (the input's dtype).
        warm_start: start from the previous call's active set when the batch size matches.
        admm_iters: ADMM iterations for a cold start (default 20).
        max_active_set_iters: active-set iterations per stage (default 25).
        fallback_admm_iters: ADMM iterations for rows that did not converge (default 2000).
        kkt_tol: KKT tolerance (default by compute dtype, see above).
        soft_state_bounds: replace the hard state bounds by the exact penalty
            ``state_penalty · Σ_t Σ_j max(0, x_{t,j} − x_max_j, x_min_j − x_{t,j})``, as ``mpc_qp``
            and ``mpc_cvxpylayers`` do (same solution as the hard problem whenever that is
            feasible and the penalty exceeds its largest state-bound multiplier; x0 may then lie
            outside the box). Solved without slack variables: a soft row's multiplier is capped
            by the penalty, and a row beyond its bound is held at that cap (a third state of
            the active-set iteration). Default hard: a plan that breaks a state bound is an
            error to be seen, not a cost to be traded.
        state_penalty: the penalty of the soft bounds (default 1e4, cost units per unit of violation).
        in_keys, out_keys: TensorDict keys.

    Attributes:
        last_stats: a :class:`~robustgame.controllers._native_qp.SolveStats` of the last solve
            (share of rows with an active bound, iterations, fallback rows, worst KKT residual).

    Raises:
        InfeasibleProblemError: rows with no feasible plan (named), e.g. state bounds that the
            control bounds cannot meet.
        SolverFailedError: rows whose KKT conditions could not be met (named).
    """

    def __init__(
        self,
        A: MatrixLike,
        B: MatrixLike,
        Q: MatrixLike,
        R: MatrixLike,
        horizon: int,
        u_min: MatrixLike | None = None,
        u_max: MatrixLike | None = None,
        x_min: MatrixLike | None = None,
        x_max: MatrixLike | None = None,
        Qf: MatrixLike | None = None,
        C: MatrixLike | None = None,
        E: MatrixLike | None = None,
        *,
        compute_dtype: str = "float64",
        warm_start: bool = True,
        admm_iters: int = 20,
        max_active_set_iters: int = 25,
        fallback_admm_iters: int = 2000,
        kkt_tol: float | None = None,
        soft_state_bounds: bool = False,
        state_penalty: float = DEFAULT_STATE_PENALTY,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
    ) -> None:
        super().__init__(A, B, Q, R, horizon, u_min, u_max, x_min, x_max, Qf, C, E, in_keys=in_keys, out_keys=out_keys)
        if compute_dtype not in _DTYPES:
            raise InvalidInputError(f"compute_dtype must be one of {sorted(_DTYPES)}, got {compute_dtype!r}")
        for name, v in (("admm_iters", admm_iters), ("max_active_set_iters", max_active_set_iters),
                        ("fallback_admm_iters", fallback_admm_iters)):
            if not isinstance(v, int) or isinstance(v, bool) or v < (1 if name == "max_active_set_iters" else 0):
                raise InvalidInputError(f"{name} must be a non-negative integer (≥ 1 for max_active_set_iters), got {v!r}")
        if kkt_tol is not None and not (kkt_tol > 0):
            raise InvalidInputError(f"kkt_tol must be positive, got {kkt_tol!r}")
        if not (isinstance(state_penalty, (int, float)) and 0 < state_penalty < float("inf")):
            raise InvalidInputError(f"state_penalty must be a positive finite number, got {state_penalty!r}")
        self.soft_state_bounds = bool(soft_state_bounds)
        self.state_penalty = float(state_penalty)
        self.compute_dtype = _DTYPES[compute_dtype]
        self.warm_start = bool(warm_start)
        self.admm_iters = admm_iters
        self.max_active_set_iters = max_active_set_iters
        self.fallback_admm_iters = fallback_admm_iters
        self.kkt_tol = kkt_tol
        self._qps: dict[tuple[torch.dtype, torch.device], NativeQP] = {}
        self._warm: ActiveSet | None = None
        self.last_stats = SolveStats()

    # -- cached shared data ---------------------------------------------------------------------
    def qp(self, dtype: torch.dtype, device: torch.device) -> NativeQP:
        """The condensed, factored QP in ``dtype`` on ``device`` (built once, then cached)."""
        key = (dtype, torch.device(device))
        if key not in self._qps:
            soft = self.state_penalty if self.soft_state_bounds else None
            self._qps[key] = NativeQP(self.problem, dtype, key[1], soft_penalty=soft)
        return self._qps[key]

    def _tol(self, dtype: torch.dtype) -> float:
        if self.kkt_tol is not None:
            return self.kkt_tol
        return 1e-9 if dtype == torch.float64 else 1e-4

    def reset_warm_start(self) -> None:
        """Forget the stored active set (the next call starts cold)."""
        self._warm = None

    # -- solve ------------------------------------------------------------------------------------
    def _solve(self, x0: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
        out_dtype = x0.dtype
        cdt = self.compute_dtype or out_dtype
        qp = self.qp(cdt, x0.device)
        N = x0.shape[0]
        x0c = x0.to(cdt)
        ref = reference.to(cdt).flatten(1)
        g = qp.linear_term(x0c, ref)
        lo, hi = qp.bounds(x0c, ref)
        with torch.no_grad():
            aset, z, factor, stats = self._search(qp, x0c.detach(), ref.detach(), g.detach(), lo.detach(), hi.detach())
        self.last_stats = stats
        if torch.is_grad_enabled() and (g.requires_grad or lo.requires_grad or hi.requires_grad):
            # the same linear system, now on the autograd tape, with the factor found by the search
            z, _, _, _ = qp.solve_active(g, lo, hi, aset, factor)
        x = qp.states(x0c, ref, z)
        return x.to(out_dtype), z.reshape(N, self.problem.horizon, self.problem.m).to(out_dtype)

    def _search(
        self, qp: NativeQP, x0: Tensor, ref: Tensor, g: Tensor, lo: Tensor, hi: Tensor
    ) -> tuple[ActiveSet, Tensor, tuple[Tensor, Tensor, Tensor], SolveStats]:
        N = g.shape[0]
        tol = self._tol(qp.dtype)
        stats = SolveStats(rows=N)
        self._check_trivially_infeasible(qp, x0, ref, lo, hi, tol)
        if qp.p == 0 or N == 0:
            none = ActiveSet(lo.new_zeros(N, qp.p, dtype=torch.bool), lo.new_zeros(N, qp.p, dtype=torch.bool))
            empty = torch.zeros(N, 0, dtype=torch.long, device=g.device)
            return none, -(g @ qp.Hinv), (empty, empty.bool(), g.new_zeros(N, 0, 0)), stats

        warm = self._warm
        if self.warm_start and warm is not None and warm.upper.shape == (N, qp.p) and warm.upper.device == g.device:
            aset0 = warm
            stats.warm_started = True
        else:
            zs, ys, it = qp.admm(g, lo, hi, self.admm_iters)
            stats.admm_iterations += it
            aset0 = qp.pdas_guess(zs, ys, lo, hi, qp.rho_base)
        z, y, aset, conv, res, it, Lbuf = qp.pdas(g, lo, hi, aset0, self.max_active_set_iters, tol)
        stats.pdas_iterations += it

        bad = (~conv).nonzero().flatten()
        if bad.numel():
            stats.fallback_rows = int(bad.numel())
            zs, ys = None, None
            # a stale warm start first gets the ordinary cold start on its failing rows
            stages = (self.fallback_admm_iters, 10 * self.fallback_admm_iters)
            if stats.warm_started:
                stages = (self.admm_iters,) + stages
            for iters in stages:
                gb, lb, hb = g[bad], lo[bad], hi[bad]
                zs, ys, it = qp.admm(gb, lb, hb, iters, zs, ys)
                stats.admm_iterations += it
                guess = qp.pdas_guess(zs, ys, lb, hb, qp.rho_base)
                zb, yb, ab, cb, rb, it, Lb = qp.pdas(gb, lb, hb, guess, self.max_active_set_iters, tol)
                stats.pdas_iterations += it
                Lbuf = qp._store_factor(Lbuf, bad[cb], Lb[cb])
                z[bad], res[bad] = zb, rb
                aset.set_rows(bad, ab)
                zs, ys = zs[~cb], ys[~cb]
                bad = bad[~cb]
                if not bad.numel():
                    break
            if bad.numel():
                self._raise_failure(qp, bad, zs, lo[bad], hi[bad], res[bad], tol)

        act = aset.active if aset.upper_sat is None else aset.active | aset.upper_sat | aset.lower_sat
        stats.active_share = float(act.any(1).double().mean()) if N else 0.0
        stats.active_constraints = float(act.sum(1).double().mean()) if N else 0.0
        stats.max_kkt_residual = float(res.max()) if N else 0.0
        if self.warm_start:
            self._warm = aset.clone()
        return aset, z, qp.final_factor(aset, Lbuf), stats

    def _check_trivially_infeasible(self, qp: NativeQP, x0: Tensor, ref: Tensor, lo: Tensor, hi: Tensor, tol: float) -> None:
        """Rows where two parallel bounds, or a bound no control can move, contradict each other."""
        viol = qp.constant_row_violation(x0, ref)
        scale = torch.ones_like(viol)
        if qp.p:
            viol = torch.maximum(viol, (lo - hi).clamp_min(0).amax(1))  # merged parallel bounds that cross
            scale = scale + torch.maximum(lo.nan_to_num(0.0, 0.0, 0.0).abs(), hi.nan_to_num(0.0, 0.0, 0.0).abs()).amax(1)
        bad = (viol > tol * scale).nonzero().flatten()
        if bad.numel():
            raise InfeasibleProblemError(
                f"mpc_native: no plan meets the state bounds for batch row(s) {_rows(bad)}: an early state "
                f"bound contradicts what the control bounds can reach (or a bound no control can move is "
                f"violated). Relax x_min/x_max or u_min/u_max, or check x0 and the reference of those rows"
            )

    def _raise_failure(self, qp: NativeQP, bad: Tensor, z: Tensor, lo: Tensor, hi: Tensor, res: Tensor, tol: float) -> None:
        Az = z @ qp.A.T
        viol = torch.where(qp.soft_rows, 0.0, torch.maximum(Az - hi, lo - Az)).clamp_min(0).amax(1)  # hard rows
        scale = 1 + torch.maximum(lo.abs().nan_to_num(0, 0, 0), hi.abs().nan_to_num(0, 0, 0)).amax(1)
        infeasible = viol > 1e-4 * scale
        if bool(infeasible.any()):
            raise InfeasibleProblemError(
                f"mpc_native: the bounds cannot all be met for batch row(s) {_rows(bad[infeasible])} "
                f"(ADMM's constraint violation stays at up to {float(viol.max()):.3g}). Relax x_min/x_max "
                f"or u_min/u_max, or check x0 and the reference of those rows"
            )
        raise SolverFailedError(
            f"mpc_native: the KKT conditions could not be met to kkt_tol={tol:g} for batch row(s) "
            f"{_rows(bad)} (worst relative residual {float(res.max()):.3g}). Try a larger "
            f"fallback_admm_iters or max_active_set_iters, compute_dtype='float64', or a looser kkt_tol"
        )

    def stats_dict(self) -> dict:
        """``last_stats`` as a plain dict."""
        return asdict(self.last_stats)
