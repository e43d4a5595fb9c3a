"""The search of ``mpc_native``'s solver: batched ADMM for a first guess, then primal-dual
active-set (PDAS) iterations that end at the exact KKT point of each row (all under ``no_grad``).

See :mod:`robustgame.controllers._native_qp` for the problem data and the equality-constrained
solve these functions call.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from robustgame.controllers._native_factor import RowFactors
from robustgame.controllers._native_qp import ActiveSet, NativeQP

__all__ = ["admm", "pdas_guess", "pdas", "kkt_residuals", "kkt_scales"]


# -- ADMM (OSQP iteration) ------------------------------------------------------------------


def _admm_inverse(qp: NativeQP, rho_scale: float) -> Tensor:
    K = qp._admm_cache.get(rho_scale)
    if K is None:
        rho = qp.rho_base * rho_scale
        M = qp.H + (qp.A.T * rho) @ qp.A  # no σ-proximal term: H is positive definite
        K = torch.cholesky_inverse(torch.linalg.cholesky(M))
        qp._admm_cache[rho_scale] = 0.5 * (K + K.T)
    return K


def admm(
    qp: NativeQP, g: Tensor, lo: Tensor, hi: Tensor, iters: int, z: Tensor | None = None, y: Tensor | None = None,
) -> tuple[Tensor, Tensor, int]:
    """``iters`` ADMM (OSQP) iterations from (z, y) (default: the unconstrained solution, y = 0).

    σ = 0 (H ≻ 0) and no over-relaxation: the iterate only has to reveal the active set, and
    this form needs seven tensor operations per iteration. The ρ scale is shared by the
    batch and adapted every 25 iterations from the median ratio of primal to dual residuals
    (OSQP's rule), so the linear system stays shared. Returns ``(z, y, iterations)``.
    """
    x = -(g @ qp.Hinv) if z is None else z.clone()
    y = torch.zeros_like(lo) if y is None else y.clone()
    zc = (x @ qp.A.T).clamp(lo, hi)
    rho_scale = 1.0
    done = 0
    while done < iters:
        K = _admm_inverse(qp, rho_scale)
        rho = qp.rho_base * rho_scale
        inv_rho = 1.0 / rho
        gK = -(g @ K)
        AK = qp.A @ K
        for _ in range(min(25, iters - done)):
            x = torch.addmm(gK, torch.addcmul(-y, rho, zc), AK)  # argmin of the augmented Lagrangian
            zt = x @ qp.A.T
            v = torch.addcmul(zt, y, inv_rho)
            zc = v.clamp(lo, hi)  # projection onto [lo, hi]
            if qp.has_soft:  # the prox of cap·dist(·, [lo, hi]): move towards the box by cap/ρ at most
                zc = v - (v - zc).clamp_(-qp.cap * inv_rho, qp.cap * inv_rho)
            y = y.addcmul_(rho, zt - zc)
            done += 1
        if done >= iters:
            break
        # adapt ρ (batch-shared) from the residual balance, as OSQP does
        Ax = x @ qp.A.T
        r_p = (Ax - zc).abs().amax(1) / (1e-30 + torch.maximum(Ax.abs().amax(1), zc.abs().amax(1)))
        Aty = y @ qp.A
        Hx = x @ qp.H
        r_d = (Hx + g + Aty).abs().amax(1) / (
            1e-30 + torch.maximum(torch.maximum(Hx.abs().amax(1), Aty.abs().amax(1)), g.abs().amax(1))
        )
        ratio = float(torch.sqrt(r_p / r_d.clamp_min(1e-30)).median())
        if ratio > 5 or ratio < 0.2:
            # quantise the scale so that the shared inverse is reused across calls
            rho_scale = float(2.0 ** round(max(-20.0, min(20.0, math.log2(rho_scale * ratio)))))
    return x, y, done

# -- the whole search ----------------------------------------------------------------------


def pdas_guess(qp: NativeQP, z: Tensor, y: Tensor, lo: Tensor, hi: Tensor, c: Tensor | float = 1.0) -> ActiveSet:
    """The active set ``{y + c(Az − hi) > 0}`` / ``{y + c(Az − lo) < 0}`` of a primal-dual point."""
    Az = z @ qp.A.T
    upper = (y + c * (Az - hi) > 0) & torch.isfinite(hi)
    lower = (y + c * (Az - lo) < 0) & torch.isfinite(lo) & ~upper
    if not qp.has_soft:
        return ActiveSet(upper, lower)
    near_cap = y.abs() >= (1 - 1e-3) * qp.cap
    usat, lsat = upper & near_cap & (Az > hi), lower & near_cap & (Az < lo)
    return ActiveSet(upper & ~usat, lower & ~lsat, usat, lsat)


def pdas(
    qp: NativeQP, g: Tensor, lo: Tensor, hi: Tensor, aset: ActiveSet, max_iters: int, tol: float,
    factor: RowFactors | None = None,
) -> tuple[Tensor, Tensor, ActiveSet, Tensor, Tensor, int, RowFactors]:
    """Primal-dual active-set iterations on every row until each row's KKT residual ≤ tol.

    Works on the shrinking subset of unconverged rows. ``factor`` (optional): the factors of
    ``aset`` (e.g. a previous call's, for the same active sets), used by the first iteration
    instead of factoring again; rows whose set then changes are factored again and patched into
    it in place (see :mod:`robustgame.controllers._native_factor`), so a warm call whose sets
    mostly hold factors only the rows that changed. Returns ``(z, y, active set, converged [M]
    bool, residual [M], iterations, factors)``, where ``factors`` holds each converged row's
    factor of its final active set (``factor`` itself when given).
    """
    M = g.shape[0]
    work = aset.clone()  # updated in place below
    if qp.has_soft and work.upper_sat is None:
        work.upper_sat, work.lower_sat = torch.zeros_like(work.upper), torch.zeros_like(work.lower)
    upper, lower, upper_sat, lower_sat = work.upper, work.lower, work.upper_sat, work.lower_sat
    scales = kkt_scales(qp, g, lo, hi)
    todo = torch.arange(M, device=g.device)
    z = y = res = factors = None
    it = 0
    while todo.numel() and it < max_iters:
        it += 1
        full = todo.numel() == M  # the first pass: no copies
        sub = work if full else work.rows(todo)
        gs, ls, hs = (g, lo, hi) if full else (g[todo], lo[todo], hi[todo])
        sc = scales if full else (scales[0][todo], scales[1][todo])
        given = factor if it == 1 else None
        zs, ys, fs, failed = qp.solve_active(gs, ls, hs, sub, given)
        r, e_hi, e_lo = kkt_residuals(qp, gs, ls, hs, zs, ys, sub, sc)
        r = torch.where(failed | torch.isnan(r), torch.full_like(r, float("inf")), r)
        ok = r <= tol
        if full:
            z, y, res = zs, ys, r
            factors = fs
        else:
            z[todo], y[todo], res[todo] = zs, ys, r
            factors.patch(todo[ok], fs, ok)
        # the rows that go on, and only they: a warm call's first pass converges on most rows
        keep = (~ok).nonzero().flatten()
        if not keep.numel():
            todo = keep
            break
        part = sub.rows(keep)
        ys, e_hi, e_lo, failed = ys[keep], e_hi[keep], e_lo[keep], failed[keep]
        # next active set: keep active rows with the right multiplier sign, add violated rows
        act = part.active
        vtol = tol * sc[0][keep][:, None]
        nu = torch.where(act, part.upper & (ys > 0), e_hi > vtol)
        nl = torch.where(act, part.lower & (ys < 0), e_lo > vtol) & ~nu
        if qp.has_soft:
            # held soft rows whose multiplier passes the penalty saturate; saturated rows that
            # are back within their bound are held at it again
            us, ls_ = part.upper_sat, part.lower_sat
            to_us, to_ls = part.upper & (ys > qp.cap), part.lower & (ys < -qp.cap)
            back_u, back_l = us & (e_hi < -vtol), ls_ & (e_lo < -vtol)
            nus = (us & ~back_u) | to_us
            nls = (ls_ & ~back_l) | to_ls
            nu = ((nu & ~us & ~ls_) | back_u) & ~nus
            nl = ((nl & ~us & ~ls_) | back_l) & ~nls & ~nu
        if bool(failed.any()):  # a singular system: restart those rows from the violated set
            nu = torch.where(failed[:, None], (e_hi > 0) & ~act, nu)
            nl = torch.where(failed[:, None], (e_lo > 0) & ~act & ~nu, nl)
        idx = todo[keep]
        upper[idx], lower[idx] = nu, nl
        if qp.has_soft:
            upper_sat[idx], lower_sat[idx] = nus, nls
        todo = idx
    if z is None:  # max_iters == 0 or no rows
        z, y = g.new_zeros(M, qp.nz), g.new_zeros(M, qp.p)
        res = g.new_full((M,), float("inf"))
        factors = RowFactors.empty_sets(M, 0, qp.p, qp.nz, g)
    return z, y, work, res <= tol, res, it, factors


# -- the KKT check ----------------------------------------------------------------------------


def kkt_scales(qp: NativeQP, g: Tensor, lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
    """Per-row scales ``[M]`` of the KKT residuals: ``1 + max|finite bound|`` and ``1 + max|g|``."""
    return qp.bound_scale(lo, hi), 1.0 + g.abs().amax(1)


def kkt_residuals(
    qp: NativeQP, g: Tensor, lo: Tensor, hi: Tensor, z: Tensor, y: Tensor, aset: ActiveSet,
    scales: tuple[Tensor, Tensor] | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """``[M]`` largest relative KKT residual of each row, and ``A z − hi``, ``lo − A z`` ``[M, p]``.

    Primal feasibility ``max(Az − hi, lo − Az, 0)`` on inactive rows, complementarity
    ``|Az − b|`` on active rows (``y = 0`` on inactive rows by construction), multiplier sign
    ``max(−y, 0)`` on upper- and ``max(y, 0)`` on lower-active rows (either sign on an
    equality row, lo = hi), stationarity ``|Hz + g + Aᵀy|``. Bound terms are divided by
    ``1 + max|finite bound|`` of the row, multiplier and stationarity terms by ``1 + max|g|``.
    """
    bscale, gscale = kkt_scales(qp, g, lo, hi) if scales is None else scales
    stat = (torch.addmm(g, z, qp.H) + qp.rows_T(y)).abs().amax(1)
    Az = qp.rows_of(z)
    e_hi, e_lo = Az - hi, lo - Az
    if qp.p == 0:
        return stat / gscale, e_hi, e_lo
    prim = torch.where(aset.upper, e_hi.abs(), torch.where(aset.lower, e_lo.abs(), torch.maximum(e_hi, e_lo)))
    sign_err = torch.where(aset.upper, -y, y)  # ≤ 0 at a KKT point on active rows
    sign_err = torch.where(aset.active & (lo != hi), sign_err, 0.0)
    if qp.has_soft and aset.upper_sat is not None:
        # a saturated row must lie beyond its bound; a held soft row's |y| ≤ its penalty
        prim = torch.where(aset.upper_sat, -e_hi, torch.where(aset.lower_sat, -e_lo, prim))
        sign_err = torch.maximum(sign_err, torch.where(aset.active, y.abs() - qp.cap, 0.0))
    res = torch.maximum(prim.amax(1).clamp_min(0.0) / bscale, torch.maximum(sign_err.amax(1).clamp_min(0.0), stat) / gscale)
    return res, e_hi, e_lo
