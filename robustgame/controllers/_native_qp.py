"""The batched solver behind ``mpc_native``: a condensed QP with one shared factorisation.

The MPC problem of :mod:`robustgame.controllers.problem`, condensed over the stacked controls
``z = U [F·m]`` (see :mod:`robustgame.controllers._condensed`), reads

    minimise   ½ zᵀ H z + gᵀ z                    g = Gx x0 + Gr Rf           [N, F·m]
    subject to lo ≤ A z ≤ hi                      lo, hi = affine in (x0, Rf)  [N, p]

Only g, lo and hi depend on the batch row; H and the constraint rows A are shared. The rows
are two-sided (one row per bounded control or state entry, so at most one side of a row is
active), rows that are parallel to an earlier row are merged into it (the tighter bound wins,
per instance), and rows that do not depend on z at all are checked for feasibility and
dropped. Merging matters: in the ARIMA problem the bound on x_1 = x0 − u_0 is parallel to the
bound on u_0, and two active parallel rows would make the active-set system singular.

Solving (all under ``no_grad``, batched over rows, never a Python loop over instances):

1. an initial active set: the one from the previous call (warm start), or a short batched
   ADMM run (OSQP's iteration; its linear system is shared by the batch, so each iteration is
   three small matrix products);
2. primal-dual active-set iterations (PDAS): on the current active set 𝒜 solve the
   equality-constrained QP exactly, ``y_𝒜 = −S⁻¹(b_𝒜 + A_𝒜 H⁻¹ g)``, ``S = A_𝒜 H⁻¹ A_𝒜ᵀ`` (a
   gathered block of the shared dual Hessian ``D = A H⁻¹ Aᵀ``, Cholesky per row; with input
   bounds only, a row with more active than free variables factors ``H_ff`` on its free
   variables instead and applies ``S⁻¹`` as the Schur complement ``H_aa − H_af H_ff⁻¹ H_fa``),
   ``z = −H⁻¹(g + A_𝒜ᵀ y_𝒜)``; keep rows whose multiplier has the right sign, add violated
   rows; stop a row when its KKT conditions hold to tolerance. The factors are kept between
   calls (:mod:`robustgame.controllers._native_factor`): a warm call factors only the rows
   whose active set changed;
3. rows that have not converged get a long ADMM run from their current point and PDAS again;
   a row that still fails raises (infeasible or solver failure, naming the rows).

The returned solution is the exact solution of the KKT system of its final active set, so
the differentiable output is that linear system with the search's factor (:meth:`NativeQP.correction`,
one autograd node in :mod:`robustgame.controllers._native_grad`).

Soft state bounds (an exact L1 penalty c·dist(a_j z, [lo_j, hi_j]) per state row) need no slack
variables: the multiplier of a soft row is capped, |y_j| ≤ c, and a row beyond its bound is
"saturated" (y_j = ±c, a constant force on z). The active-set iteration then has a third state
per row; soft rows are never merged with parallel rows (each is a penalty of its own).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from robustgame.controllers._condensed import CondensedQP
from robustgame.controllers._native_factor import RowFactors, chol_solve
from robustgame.controllers.problem import MPCProblem

__all__ = ["NativeQP", "ActiveSet", "SolveStats"]


@dataclass
class ActiveSet:
    """Per-row active sets ``[N, p]`` bool: rows held at their upper / lower bound, and (soft state
    bounds only) rows beyond their upper / lower bound, whose multiplier is then the penalty."""

    upper: Tensor
    lower: Tensor
    upper_sat: Tensor | None = None
    lower_sat: Tensor | None = None

    @property
    def active(self) -> Tensor:
        return self.upper | self.lower

    def rows(self, idx: Tensor) -> "ActiveSet":
        """The active sets of the batch rows ``idx``."""
        sat = (self.upper_sat[idx], self.lower_sat[idx]) if self.upper_sat is not None else (None, None)
        return ActiveSet(self.upper[idx], self.lower[idx], *sat)

    def set_rows(self, idx: Tensor, other: "ActiveSet") -> None:
        """Overwrite the batch rows ``idx`` with ``other`` (in place)."""
        self.upper[idx], self.lower[idx] = other.upper, other.lower
        if self.upper_sat is not None:
            self.upper_sat[idx], self.lower_sat[idx] = other.upper_sat, other.lower_sat

    def clone(self) -> "ActiveSet":
        sat = (self.upper_sat.clone(), self.lower_sat.clone()) if self.upper_sat is not None else (None, None)
        return ActiveSet(self.upper.clone(), self.lower.clone(), *sat)

    @property
    def any_held(self) -> Tensor:
        """``[N]`` rows with an active or saturated bound."""
        a = self.active if self.upper_sat is None else self.active | self.upper_sat | self.lower_sat
        return a.any(1)

    def expand_to(self, N: int, idx: Tensor) -> "ActiveSet":
        """The active sets of a batch of ``N`` rows: these sets on rows ``idx``, empty elsewhere."""
        def put(t: Tensor | None) -> Tensor | None:
            return None if t is None else t.new_zeros(N, t.shape[1]).index_copy_(0, idx, t)

        return ActiveSet(put(self.upper), put(self.lower), put(self.upper_sat), put(self.lower_sat))


@dataclass
class SolveStats:
    """What a solve did (floats and ints, for logs and tests)."""

    rows: int = 0
    active_share: float = 0.0  # share of batch rows with at least one active bound
    active_constraints: float = 0.0  # mean number of active bounds per row
    admm_iterations: int = 0
    pdas_iterations: int = 0
    searched_rows: int = 0  # rows whose unconstrained plan broke a bound (the rest need no search)
    retried_rows: int = 0  # rows that needed the long ADMM run
    fallback_rows: int = 0  # rows re-solved by the PIQP fallback (mpc_qp)
    warm_started: bool = False
    max_kkt_residual: float = 0.0  # relative, see _native_search.kkt_residuals


class NativeQP:
    """Condensed, row-merged QP data of an :class:`MPCProblem` in one dtype on one device."""

    def __init__(
        self, problem: MPCProblem, dtype: torch.dtype, device: torch.device, soft_penalty: float | None = None
    ) -> None:
        cq = CondensedQP.build(problem)  # float64, CPU
        self.n, self.m, self.q, self.F = problem.n, problem.m, problem.q, problem.horizon
        nz = cq.H.shape[0]
        self.nz = nz
        f64 = torch.float64

        # -- two-sided rows in float64: u rows (unit vectors), then x rows (rows of Γ) ----------
        rows, lo, hi, ox, orr = [], [], [], [], []
        Fq = self.F * self.q
        umin, umax = problem.u_min.repeat(self.F), problem.u_max.repeat(self.F)
        eye = torch.eye(nz, dtype=f64)
        keep_u = torch.isfinite(umin) | torch.isfinite(umax)
        if cq.K is None:  # z = U: the control rows are unit vectors
            rows.append(eye[keep_u])
            ox.append(torch.zeros(int(keep_u.sum()), self.n, dtype=f64))
            orr.append(torch.zeros(int(keep_u.sum()), Fq, dtype=f64))
        else:  # pre-stabilised: U = Mu z + Ux x0 + Ur Rf
            rows.append(cq.Mu[keep_u])
            ox.append(cq.Ux[keep_u])
            orr.append(cq.Ur[keep_u])
        lo.append(umin[keep_u])
        hi.append(umax[keep_u])
        xmin, xmax = problem.x_min.repeat(self.F), problem.x_max.repeat(self.F)
        keep_x = torch.isfinite(xmin) | torch.isfinite(xmax)
        rows.append(cq.Gamma[keep_x])
        lo.append(xmin[keep_x])
        hi.append(xmax[keep_x])
        ox.append(cq.Phi[keep_x])  # the bound is on Φx0 + ΓU + ΨRf: lo − Φx0 − ΨRf ≤ ΓU
        orr.append(cq.Psi[keep_x])
        R_all, lo_all, hi_all = torch.cat(rows), torch.cat(lo), torch.cat(hi)
        is_state = torch.cat([torch.zeros(int(keep_u.sum()), dtype=torch.bool), torch.ones(int(keep_x.sum()), dtype=torch.bool)])
        soft = soft_penalty is not None
        ox_all, or_all = torch.cat(ox), torch.cat(orr)

        # -- rows that do not depend on z: feasibility only ---------------------------------------
        norms = R_all.norm(dim=1)
        scale = float(norms.max()) if norms.numel() else 1.0
        zero = norms <= 1e-13 * max(scale, 1.0)
        check = zero & ~(is_state & soft)  # a soft bound no control can move only adds a constant
        self.const_lo, self.const_hi = lo_all[check], hi_all[check]
        self.const_ox, self.const_or = ox_all[check], or_all[check]
        R_all, lo_all, hi_all = R_all[~zero], lo_all[~zero], hi_all[~zero]
        ox_all, or_all, norms = ox_all[~zero], or_all[~zero], norms[~zero]
        is_state = is_state[~zero]

        # -- merge parallel rows: raw row j = c_j · (kept row k_j) ------------------------------
        p_raw = R_all.shape[0]
        unit = R_all / norms[:, None] if p_raw else R_all
        cos = unit @ unit.T if p_raw else torch.zeros(0, 0, dtype=f64)
        parallel = cos.abs() >= 1.0 - 1e-12
        if soft:  # a soft bound is a penalty of its own: never merged
            hard = ~is_state
            parallel = (parallel & hard[:, None] & hard[None, :]) | torch.eye(p_raw, dtype=torch.bool)
        first = parallel.to(torch.int8).argmax(dim=1) if p_raw else torch.zeros(0, dtype=torch.long)
        kept = torch.unique(first)  # sorted: u rows keep their place before x rows
        pos_of_raw = torch.searchsorted(kept, first)  # kept position of each raw row
        c = (R_all * R_all[first]).sum(1) / (R_all[first] ** 2).sum(1) if p_raw else norms
        # normalised raw bounds, as bounds on (kept row)·z
        nlo = torch.where(c > 0, lo_all, hi_all) / c
        nhi = torch.where(c > 0, hi_all, lo_all) / c
        self.raw_lo, self.raw_hi = nlo, nhi  # [p_raw] constant parts
        self.raw_ox, self.raw_or = ox_all / c[:, None], or_all / c[:, None]  # subtracted offsets
        self.first_raw = kept  # raw index of each kept row (its own bound)
        rounds = []
        member = torch.zeros(p_raw, dtype=torch.long)
        extra = [j for j in range(p_raw) if first[j] != j]
        count: dict[int, int] = {}
        for j in extra:  # group members after the first, one per kept row per round
            k = int(first[j])
            count[k] = count.get(k, 0) + 1
            member[j] = count[k]
        for r in range(1, (max(count.values()) if count else 0) + 1):
            js = torch.tensor([j for j in extra if member[j] == r], dtype=torch.long)
            full = kept.clone()  # kept rows without a member this round compare with their own bound
            full[pos_of_raw[js]] = js
            rounds.append(full)
        self.rounds = rounds
        self.A = R_all[kept]
        self.p = self.A.shape[0]
        self.num_merged = p_raw - self.p
        # soft rows: the multiplier of a row is capped by its penalty (the condensed objective is
        # half the MPC cost, so the cap is half the penalty); hard rows: no cap
        self.has_soft = soft and bool(is_state[kept].any())
        self.cap = torch.where(is_state[kept] & soft, 0.5 * (soft_penalty or 0.0), float("inf"))
        self.soft_rows = is_state[kept] & soft

        # -- shared factorisation ----------------------------------------------------------------
        H = cq.H
        L = torch.linalg.cholesky(H)
        Hinv = torch.cholesky_inverse(L)
        Hinv = 0.5 * (Hinv + Hinv.T)
        self.H, self.Hinv = H, Hinv
        self.Gx, self.Gr = cq.Gx, cq.Gr
        self.AHinv = self.A @ Hinv  # [p, nz]
        D = self.AHinv @ self.A.T
        self.D = 0.5 * (D + D.T)  # dual Hessian [p, p]
        # D = Ã Ãᵀ with Ã = A L⁻ᵀ (the rows its blocks are gathered from, below); a tiny ridge δ keeps (rare, degenerate) dependent active rows factorable; its effect on a
        # solution is about δ·|y|, far below the KKT tolerance
        self.delta = 100 * torch.finfo(dtype).eps * float(self.D.diagonal().max()) if self.p else 0.0
        A_tilde = torch.linalg.solve_triangular(L, self.A.T, upper=False).T  # [p, nz]
        # box rows: when every constraint row bounds one decision variable (input bounds only, not
        # pre-stabilised), box_coord [p] is that variable, and a row with more active than free
        # variables factors H on its free variables instead of S (see _native_factor.RowFactors)
        self.box_coord = None
        if self.p and cq.K is None:
            nnz = (self.A != 0).sum(1)
            coord = self.A.abs().argmax(1)
            if bool((nnz == 1).all()) and bool((self.A[torch.arange(self.p), coord] == 1).all()) \
                    and coord.unique().numel() == self.p:
                self.box_coord = coord
        # the rows the blocks of either kind are gathered from, in one index space: 0..p-1 the
        # constraint rows, p the dual padding, p+1+i the variable i, p+1+nz the complement padding.
        # S = Ã_𝒜 Ã_𝒜ᵀ with Ã = A L_H⁻ᵀ, and H_ff = L_H[f] L_H[f]ᵀ: rows of one table
        zrow = torch.zeros(1, nz, dtype=f64)
        self.gram_rows = torch.cat([A_tilde, zrow, L, zrow], 0)
        # ... or, for larger nz, D and H themselves with a zero row and column each, flat: the
        # block of an active set is then one gather (see _dual_blocks)
        D_ext = torch.zeros(self.p + 1, self.p + 1, dtype=f64)
        D_ext[: self.p, : self.p] = A_tilde @ A_tilde.T
        H_ext = torch.zeros(nz + 1, nz + 1, dtype=f64)
        H_ext[:nz, :nz] = H
        self.gram_flat = torch.cat([D_ext.flatten(), H_ext.flatten()])
        self.Phi, self.Gamma, self.Psi = cq.Phi, cq.Gamma, cq.Psi
        # the unconstrained solution z = Zx x0 + Zr Rf (shared gains)
        self.Zx, self.Zr = -(Hinv @ cq.Gx), -(Hinv @ cq.Gr)
        self.Wx, self.Wr = self.AHinv @ cq.Gx, self.AHinv @ cq.Gr  # A H⁻¹ g = Wx x0 + Wr Rf
        self.stabilised = cq.K is not None  # z = V of u = Kx + v (see _condensed), not U
        if self.stabilised:
            self.Mu, self.Ux, self.Ur = (t.to(dtype=dtype, device=device) for t in (cq.Mu, cq.Ux, cq.Ur))
        # the unconstrained plan's controls U = Ux0 x0 + Ur0 Rf and states X = Xx x0 + Xr Rf (shared gains;
        # U = z unless pre-stabilised): a batch's whole plan in two products per input, as lq_tracking's
        self.Ux0, self.Ur0 = (self.Zx, self.Zr) if not self.stabilised else (cq.Mu @ self.Zx + cq.Ux, cq.Mu @ self.Zr + cq.Ur)
        self.Xx, self.Xr = cq.Phi + cq.Gamma @ self.Zx, cq.Psi + cq.Gamma @ self.Zr
        # ADMM: ρ per row from the scale of D (constant rows are well balanced at ρ·D_ii ≈ 1)
        self.rho_base = 1.0 / self.D.diagonal().clamp_min(1e-12) if self.p else torch.zeros(0, dtype=f64)

        self.dtype, self.device = dtype, device
        for name in (
            "H", "Hinv", "Gx", "Gr", "Zx", "Zr", "Ux0", "Ur0", "Xx", "Xr", "Wx", "Wr", "A", "AHinv", "D", "gram_rows", "gram_flat", "Phi", "Gamma", "Psi", "raw_lo",
            "raw_hi", "raw_ox",
            "raw_or", "const_lo", "const_hi", "const_ox", "const_or", "rho_base", "cap",
        ):
            setattr(self, name, getattr(self, name).to(dtype=dtype, device=device))
        # the gradient of the correction (see _native_grad) in one product per term: [x0, Rf] gains
        self.W_in, self.raw_in = torch.cat([self.Wx, self.Wr], 1), torch.cat([self.raw_ox, self.raw_or], 1)
        # bounds that do not move with (x0, Rf) (input bounds, not pre-stabilised): skip their products
        self.fixed_bounds = not bool(self.raw_in.any())
        self.first_raw = self.first_raw.to(device)
        if self.box_coord is not None:
            self.box_coord = self.box_coord.to(device)
        # every control bounded at every step: A = I, and products with it are skipped
        self.identity_rows = self.box_coord is not None and self.p == nz and bool(
            (self.box_coord == torch.arange(nz, device=device)).all())
        self.soft_rows = self.soft_rows.to(device)
        self.rounds = [js.to(device) for js in self.rounds]
        self.eps = torch.finfo(dtype).eps
        # the per-channel boxes of the controls and states, and the scale of their tolerance (1 + max|finite
        # bound| of the controls, of the states), for the check of the unconstrained plan
        self.has_bounds = problem.has_bounds
        self.boxes = []
        for lo, hi in ((problem.u_min, problem.u_max), (problem.x_min, problem.x_max)):
            both = torch.cat([lo, hi])
            fin = both[torch.isfinite(both)]
            scale = 1.0 + (float(fin.abs().max()) if fin.numel() else 0.0)
            self.boxes.append(None if not fin.numel() else (lo.to(dtype=dtype, device=device), hi.to(dtype=dtype, device=device), scale))
        self._box_tol: dict[float, list[tuple[Tensor, Tensor] | None]] = {}
        self._admm_cache: dict[float, Tensor] = {}
        self._scratch: dict[torch.dtype, tuple[Tensor, Tensor]] = {}

    # -- instance data, differentiable in x0 and Rf --------------------------------------------
    def linear_term(self, x0: Tensor, ref: Tensor) -> Tensor:
        """g ``[N, nz]`` from x0 ``[N, n]`` and the flat reference ``[N, F·q]``."""
        return x0 @ self.Gx.T + ref @ self.Gr.T

    def bounds(self, x0: Tensor, ref: Tensor, source: bool = False) -> tuple[Tensor, ...]:
        """Row bounds ``lo, hi`` ``[N, p]`` of ``A z`` after merging parallel rows (±inf allowed); with
        ``source``, also the raw row ``[N, p]`` (long) that each of them comes from."""
        if self.fixed_bounds:
            lo_raw, hi_raw = self.raw_lo.expand(x0.shape[0], -1), self.raw_hi.expand(x0.shape[0], -1)
        else:
            off = x0 @ self.raw_ox.T + ref @ self.raw_or.T
            lo_raw, hi_raw = self.raw_lo - off, self.raw_hi - off
        # index_select, not indexing: its backward is an index_add, not a sorting index_put
        lo, hi = lo_raw.index_select(1, self.first_raw), hi_raw.index_select(1, self.first_raw)
        src_lo = src_hi = self.first_raw.expand(x0.shape[0], -1)
        for js in self.rounds:  # torch.where, not max: a deterministic one-sided choice at ties
            cand_lo, cand_hi = lo_raw.index_select(1, js), hi_raw.index_select(1, js)
            take_lo, take_hi = cand_lo > lo, cand_hi < hi
            lo, hi = torch.where(take_lo, cand_lo, lo), torch.where(take_hi, cand_hi, hi)
            if source:
                src_lo, src_hi = torch.where(take_lo, js, src_lo), torch.where(take_hi, js, src_hi)
        return (lo, hi, src_lo, src_hi) if source else (lo, hi)

    def constant_row_violation(self, x0: Tensor, ref: Tensor) -> Tensor:
        """``[N]`` violation of the bounds that no control can change (``0`` where none)."""
        if self.const_lo.numel() == 0:
            return x0.new_zeros(x0.shape[0])
        v = x0 @ self.const_ox.T + ref @ self.const_or.T
        return torch.maximum((v - self.const_hi).clamp_min(0), (self.const_lo - v).clamp_min(0)).amax(1)

    def plan(self, x0: Tensor, ref: Tensor, z: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Stacked controls ``[N, F·m]`` and states ``[N, F·n]`` of decision vectors z ``[N, nz]``, or of
        the unconstrained solution when z is ``None`` (the shared gains of the closed form)."""
        if z is None:
            return x0 @ self.Ux0.T + ref @ self.Ur0.T, x0 @ self.Xx.T + ref @ self.Xr.T
        return self.controls(x0, ref, z), z @ self.Gamma.T + x0 @ self.Phi.T + ref @ self.Psi.T

    def violated(self, U: Tensor, X: Tensor, tol: float) -> Tensor:
        """``[N]`` rows whose stacked controls U ``[N, F·m]`` or states X ``[N, F·n]`` break a bound by
        more than ``tol`` relative to ``1 + max|finite bound|`` (of the controls, of the states)."""
        if tol not in self._box_tol:
            self._box_tol[tol] = [None if box is None else (box[0] - tol * box[2], box[1] + tol * box[2])
                                  for box in self.boxes]
        N = U.shape[0]
        out = torch.zeros(N, dtype=torch.bool, device=U.device)
        for v, box in zip((U, X), self._box_tol[tol]):
            if box is None:
                continue
            # the bounds are the same at every step: compare each channel's extremes over the horizon
            # (two reductions of a float tensor; NaN counts as outside)
            lo, hi = box
            v = v.reshape(N, self.F, -1)
            out |= (~(v.amax(1) <= hi) | ~(v.amin(1) >= lo)).any(1)
        return out

    def controls(self, x0: Tensor, ref: Tensor, z: Tensor) -> Tensor:
        """Stacked controls ``[N, F·m]`` of the decision vector z (z itself unless pre-stabilised)."""
        return z if not self.stabilised else z @ self.Mu.T + x0 @ self.Ux.T + ref @ self.Ur.T

    def decision(self, x0: Tensor, ref: Tensor, U: Tensor) -> Tensor:
        """The decision vector of stacked controls U ``[N, F·m]`` (inverse of :meth:`controls`)."""
        if not self.stabilised:
            return U
        rhs = U - x0 @ self.Ux.T - ref @ self.Ur.T
        return torch.linalg.solve_triangular(self.Mu, rhs.T, upper=False).T

    def states(self, x0: Tensor, ref: Tensor, z: Tensor) -> Tensor:
        """Planned states ``[N, F+1, n]`` from x0, the flat reference and z."""
        X = x0 @ self.Phi.T + ref @ self.Psi.T + z @ self.Gamma.T
        return torch.cat([x0.unsqueeze(1), X.reshape(-1, self.F, self.n)], 1)

    def rows_of(self, z: Tensor) -> Tensor:
        """``A z`` ``[M, p]`` of z ``[M, nz]`` (a copy-free view when every row bounds its own variable)."""
        if self.identity_rows:
            return z
        if self.box_coord is not None:
            return z.index_select(1, self.box_coord)
        return z @ self.A.T

    def rows_T(self, y: Tensor) -> Tensor:
        """``Aᵀ y`` ``[M, nz]`` of y ``[M, p]``."""
        if self.identity_rows:
            return y
        if self.box_coord is not None:
            return y.new_zeros(y.shape[0], self.nz).index_add(1, self.box_coord, y)
        return y @ self.A

    # -- the equality-constrained solve on an active set ----------------------------------------
    def index_sets(self, active: Tensor) -> tuple[Tensor, Tensor]:
        """``(order [M, k], comp [M])``: per row, the indices its block is gathered from, in increasing
        order and padded (see :class:`~robustgame.controllers._native_factor.RowFactors`): its active
        constraint rows, or, where every constraint bounds one variable and more variables are
        active than free (``comp``), its free variables."""
        M, dev = active.shape[0], active.device
        cnt = active.sum(1)
        comp = self.nz - cnt < cnt if self.box_coord is not None else torch.zeros(M, dtype=torch.bool, device=dev)
        if bool(comp.any()):  # the index space of both kinds
            W = self.p + 1 + self.nz + 1
            mask = torch.zeros(M, W, dtype=torch.bool, device=dev)
            mask[:, : self.p] = active & ~comp[:, None]
            free = torch.ones(M, self.nz, dtype=torch.bool, device=dev)
            free.scatter_(1, self.box_coord.expand(M, self.p), ~active)
            mask[:, self.p + 1: self.p + 1 + self.nz] = free & comp[:, None]
            cnt = mask.sum(1)
        else:  # dual rows only: the constraint rows alone
            W, mask = self.p, active
        k = int(cnt.max()) if M else 0
        pos = torch.where(mask, mask.cumsum(1) - 1, k)  # other entries go to a dump column
        src = torch.arange(W, device=dev).expand(M, W)
        order = torch.zeros((M, k + 1), dtype=torch.long, device=dev).scatter(1, pos, src)[:, :k]
        valid = torch.arange(k, device=dev) < cnt[:, None]
        pad = torch.where(comp, self.p + 1 + self.nz, self.p)[:, None]
        return torch.where(valid, order, pad), comp

    def factor(self, active: Tensor) -> tuple[RowFactors, Tensor]:
        """The factors of the active sets ``active`` ``[M, p]`` (:class:`RowFactors`, the block of each
        row with an identity on its padding) and a ``[M]`` flag of rows where Cholesky failed."""
        order, comp = self.index_sets(active)
        M, k = order.shape
        f = RowFactors(order, order.new_zeros(0), comp, active, self.p, self.nz)
        valid = f.valid
        S = self._blocks(order, comp)
        # a tiny ridge δ on the dual blocks keeps (rare, degenerate) dependent active rows factorable;
        # H_ff is a principal block of a positive definite H and needs none
        S.diagonal(dim1=1, dim2=2).add_((~valid).to(self.dtype) + self.delta * (valid & ~comp[:, None]).to(self.dtype))
        f.L, info = torch.linalg.cholesky_ex(S)
        return f, info != 0

    #: below this many decision variables the blocks are formed as products of gathered rows, above it gathered
    GATHER_MIN_NZ = 48

    def _blocks(self, order: Tensor, comp: Tensor) -> Tensor:
        """The gathered block ``[M, k, k]`` of each row (``S`` or ``H_ff``; zeros on the padding), in a workspace.

        Two ways, chosen by size: gathering k rows of ``[Ã; L_H]`` ``[·, nz]`` and one batched
        product (``k²·nz`` flops per row) is the faster one for the paper's small problems; the
        gather of the ``k × k`` block of ``D`` or ``H`` itself (``k²`` reads per row) wins once
        ``nz`` is a few dozen (n = 12, F = 50, k ≈ 160: 107 ms against ~10 ms for 256 rows). The
        temporaries live in a workspace reused across calls: fresh multi-megabyte tensors cost
        page faults that took as long as the factorisation itself (glibc returns large blocks to
        the OS). The block is factored in place and must not outlive the next call.
        """
        M, k = order.shape
        if self.nz < self.GATHER_MIN_NZ:
            At, S = self._workspace(M, k, self.nz, 0)
            torch.index_select(self.gram_rows, 0, order.reshape(-1), out=At.view(M * k, self.nz))
            return torch.bmm(At, At.mT, out=S)
        idx, S = self._workspace(M, k, 0, k)
        # flat indices into [D_ext; H_ext]: i·(p+1) + j, or (p+1)² + i'·(nz+1) + j' with i' = i − (p+1)
        w = torch.where(comp, self.nz + 1, self.p + 1)[:, None]
        off = torch.where(comp, (self.p + 1) ** 2 - (self.p + 1) * (self.nz + 1) - (self.p + 1), 0)[:, None]
        base = order * w + off
        torch.add(base.unsqueeze(2), order.unsqueeze(1), out=idx)
        return torch.take(self.gram_flat, idx, out=S)

    def _workspace(self, M: int, k: int, nz: int, kk: int) -> tuple[Tensor, Tensor]:
        """Scratch tensors: ``[M, k, nz]`` (or, with ``kk``, a long ``[M, k, kk]``) and ``[M, k, k]``,
        grown on demand and reused."""
        first = M * k * max(nz, kk)
        second = M * k * k
        kind = torch.long if kk else self.dtype
        buf = self._scratch.get(kind)
        if buf is None or buf[0].numel() < first or buf[1].numel() < second:
            old = 0 if buf is None else buf[0].numel()
            buf = (torch.empty(max(first, 2 * old), dtype=kind, device=self.device),
                   torch.empty(max(second, 2 * old), dtype=self.dtype, device=self.device))
            self._scratch[kind] = buf
        a, b = buf
        shape = (M, k, kk) if kk else (M, k, nz)
        return a[:first].view(shape), b[:second].view(M, k, k)

    def dual_solve(self, r: Tensor, order: Tensor, L: Tensor, comp: Tensor, active: Tensor) -> Tensor:
        """``S⁻¹ r_𝒜`` on each row's active entries, zero elsewhere ``[M, p]``, for r ``[M, p]`` (finite
        on the active entries) and the factors ``(order, L, comp, active)`` of a :class:`RowFactors`.

        Dual rows: one Cholesky solve with the factor of S. Complement rows:
        ``S⁻¹ v = H_aa v − H_af H_ff⁻¹ H_fa v`` with two products by the shared H and one solve with the
        factor of ``H_ff``. Both kinds share one batched solve. Differentiable in r to any order.
        """
        M, p, nz = r.shape[0], self.p, self.nz
        if order.shape[1] == 0:
            return r.new_zeros(M, p)
        has_comp = bool(comp.any())
        if not has_comp:  # dual rows only: the gather reads r on the active rows alone
            table = torch.cat([r, r.new_zeros(M, 1)], 1)
            sol = chol_solve(L, table.gather(1, order))  # the padding reads the 0 and stays 0
            return torch.zeros_like(table).scatter(1, order, sol)[:, :p]
        # H v at the variables, v = r on the active rows placed at their variables (complement rows)
        v = torch.where(active, r, 0.0)
        t = (v if self.identity_rows else self.rows_T(v)) @ self.H
        zero = v.new_zeros(M, 1)
        table = torch.cat([r, zero, t, zero], 1)
        sol = chol_solve(L, table.gather(1, order))
        out = torch.zeros_like(table).scatter(1, order, sol)
        # H_aa v − H_af (H_ff⁻¹ H_fa v), read on the active variables of complement rows
        s = t - out[:, p + 1: p + 1 + nz] @ self.H
        return torch.where(comp[:, None] & active, self.rows_of(s), out[:, :p])

    def solve_active(
        self, g: Tensor, lo: Tensor, hi: Tensor, aset: ActiveSet, factor: RowFactors | None = None
    ) -> tuple[Tensor, Tensor, RowFactors, Tensor]:
        """Exact solution ``(z [M, nz], y [M, p])`` of the QP with the active rows as equalities.

        Sign convention: ``y > 0`` on upper-active rows and ``y < 0`` on lower-active rows at a
        KKT point; ``H z + g + Aᵀ y = 0`` holds by construction. Also returns the factors
        (for reuse; ``factor`` itself when given) and a ``[M]`` flag of rows whose Cholesky failed.
        Written in differentiable ops: autograd differentiates it in g, lo and hi (the factor
        is constant data), to any order.
        """
        y_fix = self._saturated(aset)
        if y_fix is not None:  # saturated soft rows: their multiplier is the penalty, a constant force on z
            g = g + self.rows_T(y_fix)
        z0 = -(g @ self.Hinv)
        # A H⁻¹ g = −A z0: one product by A (none for A = I) instead of one by A H⁻¹
        y, factor, failed = self._multipliers(-self.rows_of(z0), lo, hi, aset, factor)
        z = z0 - y @ self.AHinv
        return z, (y if y_fix is None else y + y_fix), factor, failed

    def correction(
        self, x0: Tensor, ref: Tensor, lo: Tensor, hi: Tensor, aset: ActiveSet, factor: RowFactors | None,
    ) -> tuple[Tensor, RowFactors]:
        """``dz = z − z_free`` ``[M, nz]``: what the KKT solve of :meth:`solve_active` adds to the
        unconstrained solution ``z_free = −H⁻¹g`` of rows x0 ``[M, n]``, ref ``[M, F·q]`` (the same
        solve, from gains ``A H⁻¹ [Gx, Gr]``, without forming g or z_free), and the factor used.
        Differentiable in x0, ref, lo and hi, to any order."""
        w = x0 @ self.Wx.T + ref @ self.Wr.T  # A H⁻¹ g
        y_fix = self._saturated(aset)
        if y_fix is not None:
            w = w + y_fix @ self.D
        y, factor, _ = self._multipliers(w, lo, hi, aset, factor)
        return -((y if y_fix is None else y + y_fix) @ self.AHinv), factor

    def _saturated(self, aset: ActiveSet) -> Tensor | None:
        """The fixed multipliers ``±cap`` ``[M, p]`` of saturated soft rows (``None`` without them)."""
        if not (self.has_soft and aset.upper_sat is not None):
            return None
        return torch.where(aset.upper_sat, self.cap, torch.where(aset.lower_sat, -self.cap, 0.0))

    def _multipliers(
        self, w: Tensor, lo: Tensor, hi: Tensor, aset: ActiveSet, factor: RowFactors | None,
    ) -> tuple[Tensor, RowFactors, Tensor]:
        """``y`` ``[M, p]`` = −S⁻¹(b_𝒜 + w_𝒜) on the active rows (0 elsewhere), ``w = A H⁻¹ g``; the
        factors and a ``[M]`` flag of failed Cholesky factorisations."""
        if factor is None:
            factor, failed = self.factor(aset.active)
        else:
            failed = torch.zeros(w.shape[0], dtype=torch.bool, device=w.device)
        r = torch.where(aset.upper, hi, lo) + w
        y = -self.dual_solve(r, factor.order, factor.L, factor.comp, factor.active)
        return y, factor, failed

    def active_set_of(self, g: Tensor, lo: Tensor, hi: Tensor, z: Tensor, rel: float = 1e-7) -> tuple[ActiveSet, Tensor]:
        """The active set that a known solution z ``[M, nz]`` (another solver's) holds, and a ``[M]``
        flag of rows where that set's KKT solve reproduces z (to 1e-6 relative).

        Bounds within ``rel · (1 + max|finite bound|)`` of tight are held; with soft bounds, rows
        beyond their bound are saturated. On the flagged rows, :meth:`solve_active` on this set is
        the exact (and twice differentiable) solution map of every backend.
        """
        Az = self.rows_of(z)
        tight = rel * self.bound_scale(lo, hi)[:, None]
        upper = ((hi - Az).abs() <= tight) & torch.isfinite(hi)
        lower = ((Az - lo).abs() <= tight) & torch.isfinite(lo) & ~upper
        if self.has_soft:
            usat, lsat = (Az - hi > tight) & self.soft_rows, (lo - Az > tight) & self.soft_rows
            aset = ActiveSet(upper & ~usat, lower & ~lsat, usat, lsat)
        else:
            aset = ActiveSet(upper, lower)
        zn, _, _, failed = self.solve_active(g, lo, hi, aset)
        ok = ~failed & ((zn - z).abs().amax(1) <= 1e-6 * (1 + z.abs().amax(1)))
        return aset, ok

    def bound_scale(self, lo: Tensor, hi: Tensor) -> Tensor:
        """Per-row scale ``[M]`` of bound residuals: ``1 + max|finite bound|``."""
        if not self.p:
            return lo.new_ones(lo.shape[0])
        return 1.0 + torch.maximum(lo.nan_to_num(0.0, 0.0, 0.0).abs(), hi.nan_to_num(0.0, 0.0, 0.0).abs()).amax(1)
