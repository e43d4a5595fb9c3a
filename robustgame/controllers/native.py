"""``mpc_native``: the constrained MPC solved exactly in batched torch, twice differentiable.

See :class:`NativeMPC`; the solver itself is in :mod:`robustgame.controllers._native_qp`.
"""

from __future__ import annotations

import warnings
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping, Sequence

import torch
from tensordict.utils import NestedKey
from torch import Tensor

from robustgame.controllers._native_grad import correction
from robustgame.controllers._native_qp import ActiveSet, NativeQP, SolveStats
from robustgame.controllers._native_factor import RowFactors
from robustgame.controllers._native_search import admm, pdas, pdas_guess
from robustgame.controllers.base import ControllerBase, SolverFallbackWarning
from robustgame.controllers.problem import MPCProblem, _rows
from robustgame.controllers.qp import DEFAULT_STATE_PENALTY
from robustgame.errors import InfeasibleProblemError, InvalidInputError, SolverFailedError
from robustgame.registry import register

__all__ = ["NativeMPC"]

_DTYPES = {"float64": torch.float64, "float32": torch.float32, "input": None}


@dataclass
class _Found:
    """What the search found for the batch rows ``rows`` ``[M]`` that needed one: their decision
    vectors ``z`` ``[M, nz]`` (no grad), active sets (``None``: no bound any control can move),
    factors and multipliers ``y`` ``[M, p]`` of those sets (``None``: some row came from the
    fallback; factor again); ``straight`` ``[M]`` marks rows whose value came from the PIQP
    fallback, ``qp_rows`` the batch rows whose gradient must come from ``mpc_qp``."""

    z: Tensor
    rows: Tensor
    aset: ActiveSet | None
    factor: RowFactors | None
    stats: SolveStats
    straight: Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.bool))
    qp_rows: Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.long))
    y: Tensor | None = None


@register("controller", "mpc_native")
class NativeMPC(ControllerBase):
    """The MPC problem of :mod:`robustgame.controllers.problem`, solved exactly for a whole batch.

    Index convention (design §1): given x_0 and a reference r_1..r_F (``reference[:, t-1] = r_t``),
    minimise Σ_{t=1..F} (C x_t − r_t)ᵀQ(C x_t − r_t) (Q_F at t = F) + Σ_{t=0..F−1} u_tᵀRu_t subject
    to x_{t+1} = A x_t + B u_t + E r_{t+1}, u_min ≤ u_t ≤ u_max (t = 0..F−1) and
    x_min ≤ x_t ≤ x_max (t = 1..F). Returns x ``[N, F+1, n]`` (``x[:, 0] = x0``) and u ``[N, F, m]``.

    **Method.** The QP is condensed over the stacked controls (pre-stabilised when the open loop
    makes it ill-conditioned; see :mod:`robustgame.controllers._condensed`); its Hessian and
    constraint rows are the same for every batch row, so they are factored once (per dtype and
    device) and cached. First the unconstrained plan of every row comes from the shared gains
    (two matrix products, as in ``lq_tracking``); it is the solution of every row where it meets
    all bounds, and only the other rows are searched. Their active set is found with batched
    tensor iterations under ``no_grad`` — the previous call's active set when ``warm_start``
    and the batch size match (with its Cholesky factors, so a row whose set still holds costs
    one solve and its KKT check), else a short ADMM run — and made exact by primal-dual
    active-set iterations, each of which solves the equality-constrained KKT system of the
    current active set exactly (a Cholesky factor per row of a gathered block of the shared
    dual Hessian, or, with input bounds only and more active than free controls, of the
    Hessian on the free controls; the factors are kept between calls and a warm call factors
    only the rows whose active set changed, see :mod:`robustgame.controllers._native_factor`).
    Rows that do not converge get a long ADMM run and more active-set iterations; rows that still miss ``kkt_tol`` are re-solved by PIQP (``mpc_qp``) with a
    :class:`~robustgame.controllers.base.SolverFallbackWarning` that counts them (also
    ``stats_dict()["fallback_rows"]``); only a failure of that fallback too raises. There is no
    Python loop over instances.

    **Exactness.** Every returned row satisfies its KKT conditions — primal feasibility,
    multiplier signs, complementarity and stationarity, of the condensed QP — to ``kkt_tol``
    relative to ``1 + max|bound|`` (bounds) and ``1 + max|g|`` (multipliers, stationarity);
    default ``kkt_tol`` is 1e-9 when computing in float64 and 1e-4 in float32. The solution
    is the exact solution of the KKT system of its active set, so in float64 it is accurate
    to about 1e-12 relative; float32 inputs are computed in float64 by default and returned
    as float32.

    **Gradients.** With the active set fixed, the solution is an affine function of
    (x0, reference): ``z = −H⁻¹(g + A_𝒜ᵀ y_𝒜)``, ``y_𝒜 = −S⁻¹(b_𝒜 + A_𝒜H⁻¹g)``. That final solve is
    one autograd node (:mod:`robustgame.controllers._native_grad`) on the searched rows, added to
    the unconstrained plan; its backward is one Cholesky solve with the search's factor and a few
    matrix products, written in differentiable ops. So gradients come from the optimality
    conditions, not from unrolled iterations, and they are themselves differentiable
    (``create_graph=True``): Hessian-vector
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
    ``k`` (the largest number of active bounds in the batch, or of free controls where that is
    smaller) and one solve, on the rows that have not converged yet; no batched LU is ever
    used. A warm call whose active sets hold costs one batched solve forward and one backward
    with the kept factors (at n = 12, m = 6, F = 50, N = 256 about 5× ``lq_tracking``, see
    ``benchmarks/results/scale.md``). The controller keeps scratch buffers, the last active
    sets and their factors: use one instance per thread.

    Args:
        problem, A, B, Q, R, horizon, u_min, u_max, x_min, x_max, Qf, C, E: the MPC problem, as for
            :class:`~robustgame.controllers.base.ControllerBase`.
        compute_dtype: ``"float64"`` (default), ``"float32"`` or ``"input"`` (the input's dtype).
        warm_start: start from the active set of the last call with the same batch size (kept for
            the last few sizes, :attr:`WARM_SIZES`).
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

    Threads: the work per call is many small tensor operations. With more than one torch
    thread on a machine whose cores are shared, every operation waits for a busy core, and
    calls became 10–30× slower (``benchmarks/results/game.md``); use ``torch.set_num_threads(1)``
    (the runner's ``threads``) unless the cores are yours alone.

    Raises:
        InvalidInputError: (when built) a problem whose dense condensed matrices would take more
            than :attr:`MAX_DENSE_BYTES` (e.g. an absurd horizon), before anything is allocated.
        InfeasibleProblemError: rows with no feasible plan (named), e.g. state bounds that the
            control bounds cannot meet (found early, or by the PIQP fallback).
        SolverFailedError: rows that neither this solver nor its PIQP fallback could solve (named).
    """

    def __init__(
        self,
        problem: MPCProblem | Mapping[str, Any] | None = None,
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
        **fields: Any,
    ) -> None:
        super().__init__(problem, in_keys=in_keys, out_keys=out_keys, **fields)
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
        self._check_size()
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
        # the factors of self._warm's sets (their rows and batch size), patched in place by the next call
        self._factors: RowFactors | None = None
        # the warm starts of other batch sizes, most recent last: a game alternates sizes (the
        # inner maximisation's attacked rows, then the whole batch; a validation set), and each
        # size's next call is then warm as well
        self._other_sizes: OrderedDict[int, tuple[ActiveSet, tuple | None]] = OrderedDict()
        self._fallback_qp: Any = None
        self.last_stats = SolveStats()

    #: the most memory (bytes) the dense condensed matrices of one compute dtype may take
    MAX_DENSE_BYTES = 8 * 2**30

    def dense_bytes(self) -> int:
        """An estimate of the memory of the condensed problem's dense matrices in float64: the
        predictions Φ, Γ, Ψ and their gains (``[F·n, F·m + F·q]`` each), H and its inverse
        (``[F·m, F·m]``), the constraint rows and the dual Hessian (``p ≤ F·(m + n)`` rows)."""
        p = self.problem
        F, n, m, q = p.horizon, p.n, p.m, p.q
        nz = F * m
        bounded = (torch.isfinite(p.u_min) | torch.isfinite(p.u_max)).sum() + (torch.isfinite(p.x_min) | torch.isfinite(p.x_max)).sum()
        rows = F * int(bounded)  # one two-sided row per bounded channel and step
        entries = (3 * F * n * (nz + F * q) + 4 * nz * nz + 4 * nz * F * q + 3 * rows * nz + 2 * rows * rows
                   + 2 * rows * F * q + (F * q) ** 2)
        return 8 * entries

    def _check_size(self) -> None:
        """Refuse, before allocating anything, a problem whose dense condensed form cannot fit."""
        need = self.dense_bytes()
        if need > self.MAX_DENSE_BYTES:
            p = self.problem
            raise InvalidInputError(
                f"mpc_native condenses the problem into dense matrices of about {need / 2**30:.1f} GiB for "
                f"horizon F = {p.horizon}, n = {p.n}, m = {p.m} (they grow like F²·(n + m)²), more than "
                f"NativeMPC.MAX_DENSE_BYTES = {self.MAX_DENSE_BYTES / 2**30:.1f} GiB; shorten the horizon, or "
                f"raise the limit if the memory is there")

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

    #: batch sizes whose warm start is kept besides the current one
    WARM_SIZES = 4

    def reset_warm_start(self) -> None:
        """Forget the stored active sets (the next call of every batch size starts cold)."""
        self._warm = self._factors = None
        self._other_sizes.clear()

    def _use_warm_start_of(self, N: int) -> None:
        """Make the warm start of batch size N the current one, keeping the current one aside."""
        current = None if self._warm is None else self._warm.upper.shape[0]
        if current == N:
            return
        if current is not None:
            self._other_sizes[current] = (self._warm, self._factors)
            self._other_sizes.move_to_end(current)
            while len(self._other_sizes) > self.WARM_SIZES:
                self._other_sizes.popitem(last=False)
        self._warm, self._factors = self._other_sizes.pop(N, (None, None))

    # -- solve ------------------------------------------------------------------------------------
    def _solve(self, x0: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
        out_dtype = x0.dtype
        cdt = self.compute_dtype or out_dtype
        qp = self.qp(cdt, x0.device)
        N = x0.shape[0]
        if self.warm_start:
            self._use_warm_start_of(N)
        x0c = x0.to(cdt)
        ref = reference.to(cdt).flatten(1)
        taped = torch.is_grad_enabled() and (x0c.requires_grad or ref.requires_grad)
        # the unconstrained plan, controls U and states X (on the autograd tape when a gradient is
        # wanted): it is the solution of every row where it meets all bounds, and only the other rows
        # are searched (the shared gains of the closed form: as cheap as lq_tracking for the batch)
        U, X = qp.plan(x0c, ref)
        tol = self._tol(qp.dtype)
        stats = SolveStats(rows=N)
        with torch.no_grad():
            todo = qp.violated(U, X, tol).nonzero().flatten() if N and qp.has_bounds else None
        self.last_stats = stats
        if todo is None:  # an empty batch, or no bounds
            return self._output(x0c, U, X, out_dtype)
        if not todo.numel():
            if self.warm_start:  # every row's active set is empty: the next call starts from that
                empty = torch.zeros(N, qp.p, dtype=torch.bool, device=x0.device)
                self._warm = ActiveSet(empty, empty.clone())
                self._factors = RowFactors.empty_sets(0, 0, qp.p, qp.nz, ref)
                self._factors.rows, self._factors.N = todo, N
            return self._output(x0c, U, X, out_dtype)
        x0t, reft = x0c.index_select(0, todo), ref.index_select(0, todo)  # backward: index_add
        with torch.no_grad():
            lo, hi, src_lo, src_hi = qp.bounds(x0t, reft, source=True)
            g = qp.linear_term(x0t, reft)
            found = self._search(qp, x0c.detach(), ref.detach(), todo, g, lo, hi, stats)
        self.last_stats = found.stats
        if found.aset is None:  # only bounds that no control can move, and they hold
            return self._output(x0c, U, X, out_dtype)
        if not taped:
            Ut, Xt = qp.plan(x0t, reft, found.z)
            return self._output(x0c, U.index_copy(0, todo, Ut), X.index_copy(0, todo, Xt), out_dtype)
        # the active set's KKT solve again, with the search's factor, now on the autograd tape: what it
        # adds to the unconstrained plan of these rows
        factor = found.factor
        if factor is None:  # rows from the fallback: factor their active sets
            factor, _ = qp.factor(found.aset.active)
        dz = correction(qp, x0t, reft, found.aset, factor, (lo, hi, src_lo, src_hi), found.y)
        if bool(found.straight.any()) or found.qp_rows.numel():
            z0 = -(qp.linear_term(x0t, reft) @ qp.Hinv)  # these rows' unconstrained solution, taped
            if bool(found.straight.any()):  # PIQP's value, this active set's (exact) gradient
                dz = torch.where(found.straight[:, None], dz + (found.z - z0 - dz).detach(), dz)
            if found.qp_rows.numel():  # no usable active set: mpc_qp's own (first-order) gradient
                r = found.qp_rows
                _, u_fb = self._fallback().solve_rows(x0c[r], reference.to(cdt)[r], row_ids=r.tolist())
                pos = torch.searchsorted(todo, r)
                z_fb = qp.decision(x0c[r], ref[r], u_fb.reshape(r.numel(), -1).to(cdt))
                dz = dz.index_copy(0, pos, z_fb - z0[pos])
        dU = dz if not qp.stabilised else dz @ qp.Mu.T
        return self._output(x0c, U.index_add(0, todo, dU), X.index_add(0, todo, dz @ qp.Gamma.T), out_dtype)

    def _output(self, x0c: Tensor, U: Tensor, X: Tensor, out_dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        """``(x [N, F+1, n], u [N, F, m])`` in ``out_dtype`` from x0, the stacked controls U and states X."""
        N, F, n, m = x0c.shape[0], self.problem.horizon, self.problem.n, self.problem.m
        x = torch.cat([x0c.unsqueeze(1), X.reshape(N, F, n)], 1)
        return x.to(out_dtype), U.reshape(N, F, m).to(out_dtype)

    def _search(
        self, qp: NativeQP, x0: Tensor, ref: Tensor, todo: Tensor, gt: Tensor, lt: Tensor, ht: Tensor, stats: SolveStats,
    ) -> _Found:
        """Active sets for the batch rows ``todo`` ``[M]`` (whose unconstrained plan breaks a bound), from
        their linear term ``gt`` and bounds ``lt, ht`` ``[M, ·]``; x0, ref: the whole batch."""
        N = x0.shape[0]
        tol = self._tol(qp.dtype)
        none = torch.zeros(0, dtype=torch.long, device=x0.device)
        warm = self._warm
        usable = self.warm_start and warm is not None and warm.upper.shape == (N, qp.p) and warm.upper.device == x0.device
        stats.warm_started = bool(usable)
        stats.searched_rows = int(todo.numel())
        self._check_trivially_infeasible(qp, x0[todo], ref[todo], lt, ht, tol, todo)
        if qp.p == 0:
            return _Found(gt.new_zeros(0, qp.nz), todo, None, None, stats)
        factor0 = None
        if usable:
            aset0 = warm.rows(todo)
            factor0 = self._warm_factor(qp, todo)
        else:
            zs, ys, it = admm(qp, gt, lt, ht, self.admm_iters)
            stats.admm_iterations += it
            aset0 = pdas_guess(qp, zs, ys, lt, ht, qp.rho_base)
        zt, yt, aset, conv, res, it, factors = pdas(qp, gt, lt, ht, aset0, self.max_active_set_iters, tol, factor0)
        stats.pdas_iterations += it

        bad = (~conv).nonzero().flatten()  # positions in todo
        straight = torch.zeros(todo.numel(), dtype=torch.bool, device=x0.device)
        qp_rows = none
        if bad.numel():
            stats.retried_rows = int(bad.numel())
            zs, ys = None, None
            # a stale warm start first gets the ordinary cold start on its failing rows
            stages = (self.fallback_admm_iters, 10 * self.fallback_admm_iters)
            if usable:
                stages = (self.admm_iters,) + stages
            for iters in stages:
                gb, lb, hb = gt[bad], lt[bad], ht[bad]
                zs, ys, it = admm(qp, gb, lb, hb, iters, zs, ys)
                stats.admm_iterations += it
                guess = pdas_guess(qp, zs, ys, lb, hb, qp.rho_base)
                zb, yb, ab, cb, rb, it, fb = pdas(qp, gb, lb, hb, guess, self.max_active_set_iters, tol)
                stats.pdas_iterations += it
                factors.patch(bad[cb], fb, cb)
                zt[bad], yt[bad], res[bad] = zb, yb, rb
                aset.set_rows(bad, ab)
                zs, ys = zs[~cb], ys[~cb]
                bad = bad[~cb]
                if not bad.numel():
                    break
            if bad.numel():
                qp_rows = self._fall_back(qp, x0, ref, todo, bad, zt, aset, straight, lt, ht)
                stats.fallback_rows = int(bad.numel())
                res[bad] = 0.0  # certified by the fallback's own polish
        stats.active_share = float(aset.any_held.sum()) / N
        act = aset.active if aset.upper_sat is None else aset.active | aset.upper_sat | aset.lower_sat
        stats.active_constraints = float(act.sum()) / N
        stats.max_kkt_residual = float(res.max())
        exact = not bool(straight.any()) and not qp_rows.numel()
        factor = factors if exact else None
        if factor is not None:
            factor.rows, factor.N = todo, N
            factor.compact()
        if self.warm_start:
            self._warm = aset.expand_to(N, todo)
            # the factor of every searched row's final active set, which is its next warm start
            self._factors = factor
        return _Found(zt, todo, aset, factor, stats, straight, qp_rows, y=yt if exact else None)

    def _warm_factor(self, qp: NativeQP, todo: Tensor) -> RowFactors | None:
        """The factors of the warm active sets of the rows ``todo``: the previous call's where that call
        searched the row, an empty set (identity) elsewhere; ``None`` where the previous call kept
        none. The previous call's own buffer when the rows are the same (patched in place then)."""
        f = self._factors
        if f is None or f.N != self._warm.upper.shape[0]:
            return None
        if f.L.dtype != qp.dtype or f.L.device != todo.device:  # another compute dtype or device
            return None
        return f.for_rows(todo)

    def _fallback(self) -> Any:
        """The PIQP controller (``mpc_qp``) on the same problem, built on first use."""
        if self._fallback_qp is None:
            from robustgame.controllers.qp import MPCQP

            self._fallback_qp = MPCQP(self.problem, soft_state_bounds=self.soft_state_bounds,
                                      state_penalty=self.state_penalty)
        return self._fallback_qp

    def _fall_back(
        self, qp: NativeQP, x0: Tensor, ref: Tensor, todo: Tensor, bad: Tensor, zt: Tensor, aset: ActiveSet,
        straight: Tensor, lo: Tensor, hi: Tensor,
    ) -> Tensor:
        """Re-solve the rows ``todo[bad]`` with PIQP (their z goes into ``zt``, their active set into
        ``aset``); returns the batch rows whose gradient must come from ``mpc_qp`` itself.

        The exact gradient of the fallback's solution is that of its active set, the bounds it
        holds tight. Where the native KKT solve on that set reproduces the fallback's plan, that
        solve gives the (twice differentiable) gradient; elsewhere ``mpc_qp``'s KKT backward does.
        Raises the fallback's named error if it fails too (infeasible rows, solver failure).
        """
        rows = todo[bad]
        F, q = self.problem.horizon, self.problem.q
        try:
            _, u_fb = self._fallback().solve_rows(
                x0[rows].to(torch.float64), ref[rows].to(torch.float64).reshape(-1, F, q), row_ids=rows.tolist())
        except (InfeasibleProblemError, SolverFailedError) as exc:
            raise type(exc)(f"mpc_native (rows re-solved by its PIQP fallback): {exc}") from exc
        warnings.warn(
            f"mpc_native: {rows.numel()} of {x0.shape[0]} row(s) missed kkt_tol={self._tol(qp.dtype):g} and were "
            f"re-solved by its PIQP fallback (mpc_qp); stats_dict()['fallback_rows'] counts them",
            SolverFallbackWarning, stacklevel=5,
        )
        zb = qp.decision(x0[rows], ref[rows], u_fb.reshape(rows.numel(), -1).to(qp.dtype))
        zt[bad] = zb
        guess, ok = qp.active_set_of(qp.linear_term(x0[rows], ref[rows]), lo[bad], hi[bad], zb)
        aset.set_rows(bad, guess)
        straight[bad] = ok
        return rows[~ok]

    def _check_trivially_infeasible(
        self, qp: NativeQP, x0: Tensor, ref: Tensor, lo: Tensor, hi: Tensor, tol: float, row_ids: Tensor
    ) -> None:
        """Rows (batch rows ``row_ids``) where two parallel bounds, or a bound no control can move,
        contradict each other."""
        if qp.p and qp.const_lo.numel() == 0 and not float((lo - hi).amax()) > 0:
            return  # the common case: no bound no control can move, no crossing bounds (few operations)
        viol = qp.constant_row_violation(x0, ref)
        scale = torch.ones_like(viol)
        if qp.p:
            viol = torch.maximum(viol, (lo - hi).clamp_min(0).amax(1))  # merged parallel bounds that cross
            scale = scale + torch.maximum(lo.nan_to_num(0.0, 0.0, 0.0).abs(), hi.nan_to_num(0.0, 0.0, 0.0).abs()).amax(1)
        bad = row_ids[(viol > tol * scale).nonzero().flatten()]
        if bad.numel():
            raise InfeasibleProblemError(
                f"mpc_native: no plan meets the state bounds for batch row(s) {_rows(bad)}: an early state "
                f"bound contradicts what the control bounds can reach (or a bound no control can move is "
                f"violated). Relax x_min/x_max or u_min/u_max, or check x0 and the reference of those rows"
            )

    def stats_dict(self) -> dict:
        """``last_stats`` as a plain dict."""
        return asdict(self.last_stats)
