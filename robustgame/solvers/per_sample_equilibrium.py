"""The local-minimax check of a game whose max player is a per-sample perturbation in a box.

With a per-sample adversary (``"pgd"``) the max player's variable is δ = (z_1, …, z_n), one
normalised perturbation ``z_i [H, k]`` per attacked sample in the box |z| ≤ b, and

    𝒥(θf, z) = (1/N) Σ_i 𝒥_i(θf, z_i),

so the max player's Hessian H_zz is block-diagonal: one ``[d, d]`` block A_i per sample,
d = H·k. At a point (θf, z*) the check tests (design §2 with a box):

* max player, first order, per sample: the projected gradient vanishes (coordinates at a
  bound may push outward);
* max player, second order, per sample: A_i restricted to the *free* coordinates (not at a
  bound with an outward gradient) is negative definite; exact, from d Hessian-vector products
  for all samples at once;
* min player, first order: ∇θf 𝒥 = 0 (at z* this is Danskin's gradient of max_z 𝒥);
* local minimax (Stackelberg): the Schur complement on the free coordinates,
  S = H_ff − Σ_i B_i (A_i^FF)⁻¹ B_iᵀ with B_i = ∂²𝒥/∂θf∂z_i, is positive semidefinite: the
  Hessian of θf ↦ max_z 𝒥, so the forecaster cannot lower the worst case to second order.

Local Nash additionally needs H_ff ⪰ 0. Hessian-vector products come from
:class:`~robustgame.solvers._oracle.Oracle` (double backward, or central differences where the
closure's backward is not twice differentiable).
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor

from robustgame.costs import control_cost
from robustgame.errors import InvalidInputError
from robustgame.solvers._hvp import lanczos_extremes, verdict_lanczos_tol
from robustgame.solvers._oracle import Method, Oracle, json_safe
from robustgame.solvers.base import as_param_set, td_leaves

__all__ = ["PerSampleMinimaxReport", "check_per_sample_minimax"]


@dataclass
class PerSampleMinimaxReport:
    """The result of :func:`check_per_sample_minimax`.

    Per-sample quantities are in units of the sample's own cost 𝒥_i and of the normalised
    perturbation z; H_ff and the Schur complement are those of the batch mean 𝒥 (as in
    :class:`~robustgame.solvers.equilibrium.EquilibriumReport`). Sample indices are rows of the
    checked TensorDict.

    Attributes:
        game_cost: 𝒥 at the point.
        num_samples, num_attacked: rows, and rows with a perturbation (``adv_mask``).
        per_sample_dim: d = H·k; num_min_params: size of θf.
        grad_norm_min, grad_norm_min_rel, param_norm_min: ‖∇θf 𝒥‖, the same over ‖θf‖, ‖θf‖.
        min_first_order, max_first_order, max_second_order: the three conditions (the max
            player's hold on every sample).
        num_active, num_free: coordinates, over all samples, at a bound with an outward
            gradient, and the others.
        num_kinks: non-stationary samples where 𝒥_i, moved a little along its projected
            gradient, falls (at two step lengths): there the gradient is not a derivative (a
            kink: a ReLU, a controller constraint switching), so the smooth test does not apply
            and the point may be a nonsmooth maximum; the other non-stationary samples can still
            rise, so the attack stopped early there.
        grad_norm_max: the largest per-sample ‖projected ∇z_i 𝒥_i‖ (the max player's
            first-order residual).
        hess_max_eig: the largest top eigenvalue of the blocks A_i^FF, per-sample units (None
            if no sample has a free coordinate); it must be < 0.
        hess_min_eig, hess_min_spectrum: smallest, and [smallest, largest], eigenvalue of H_ff.
        schur_min_eig: smallest eigenvalue of S (None where it was not formed).
        is_local_minimax, is_local_nash: the verdicts.
        failures: each failed condition in words (which samples, by how much).
        max_stationarity_failures, max_curvature_failures: the worst failing samples
            (at most ``max_listed`` each), as dicts.
        block_diagonal_error: relative error of the block-diagonal model of H_zz along a random
            direction (large: the samples are not independent, e.g. batch statistics).
        method, method_reason, eig_method, tolerances, hvp_count, seconds, notes: as in
            :class:`~robustgame.solvers.equilibrium.EquilibriumReport`.
        per_sample: per-sample tensors (``projected_grad_norm``, ``hess_max_eig``, ``num_free``,
            ``stationary``, ``curvature_ok``), not part of :meth:`to_dict`.
    """

    game_cost: float
    num_samples: int
    num_attacked: int
    per_sample_dim: int
    num_min_params: int
    grad_norm_min: float
    grad_norm_min_rel: float | None
    param_norm_min: float
    min_first_order: bool
    max_first_order: bool
    max_second_order: bool
    num_active: int
    num_free: int
    num_kinks: int
    grad_norm_max: float
    hess_max_eig: float | None
    hess_min_eig: float
    hess_min_spectrum: list[float]
    schur_min_eig: float | None
    is_local_minimax: bool
    is_local_nash: bool
    failures: list[str]
    max_stationarity_failures: list[dict[str, float]]
    max_curvature_failures: list[dict[str, float]]
    block_diagonal_error: float
    method: str
    method_reason: str
    eig_method: str
    tolerances: dict[str, float]
    hvp_count: int = 0
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)
    per_sample: dict[str, Tensor] = field(default_factory=dict, repr=False)

    @property
    def verdict(self) -> str:
        if self.is_local_minimax:
            return "local Nash, local minimax" if self.is_local_nash else "not a local Nash, local minimax"
        return "not a local minimax: " + "; ".join(self.failures)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (without ``per_sample``), with ``verdict`` added."""
        out = {k: json_safe(v) for k, v in asdict(self).items() if k != "per_sample"}
        out["verdict"] = self.verdict
        return out

    def __str__(self) -> str:
        schur = "n/a" if self.schur_min_eig is None else f"{self.schur_min_eig:.4g}"
        return (f"PerSampleMinimaxReport: {self.verdict}\n"
                f"  𝒥 = {self.game_cost:.6g}; ‖∇f‖ = {self.grad_norm_min:.3g}; max per-sample ‖proj ∇z‖ = "
                f"{self.grad_norm_max:.3g}; {self.num_active} active / {self.num_free} free coordinates\n"
                f"  eig(H_ff) ∈ [{self.hess_min_spectrum[0]:.4g}, {self.hess_min_spectrum[1]:.4g}], "
                f"min eig(S) = {schur}; {self.num_attacked} of {self.num_samples} samples attacked, "
                f"{self.hvp_count} Hessian-vector products, {self.seconds:.2f} s")


def _masked(A: Tensor, free: Tensor, fill: Tensor) -> Tensor:
    """A ``[n, d, d]`` with the rows and columns of non-free coordinates cleared and ``fill [n]``
    on their diagonal, so its spectrum is eig(A^FF) plus ``fill`` once per non-free coordinate."""
    keep = free.unsqueeze(-1) & free.unsqueeze(-2)
    M = torch.where(keep, A, torch.zeros((), dtype=A.dtype, device=A.device))
    return M + torch.diag_embed((~free).to(A.dtype) * fill.unsqueeze(-1))


def _kinks(game_cost, tensordict, history, idx, adv, cost_true, z, b, pg, pg_norm, stationary):
    """Per sample: the slope of 𝒥_i along its projected gradient (step ε = √eps·b̄, in the dtype),
    and whether the sample is on a kink: 𝒥_i falls along that ascent direction (at ε and 100 ε),
    which a differentiable function cannot do for small steps."""
    n = z.shape[0]
    slope = torch.full((n,), float("nan"), dtype=torch.float64, device=z.device)
    if bool(stationary.all()):
        return torch.zeros(n, dtype=torch.bool, device=z.device), slope

    def cost(zz: Tensor) -> Tensor:
        with torch.no_grad():
            h = history.index_copy(0, idx, adv.compose(history[idx], zz))
            return game_cost.terms(tensordict, h, cost_true)["total"][idx].to(torch.float64)

    direction = pg / pg_norm.clamp_min(torch.finfo(pg.dtype).tiny).reshape(-1, 1, 1)
    base = cost(z)
    eps = float(torch.finfo(z.dtype).eps) ** 0.5 * b.mean().item()
    slopes = [(cost(torch.maximum(torch.minimum(z + e * direction, b), -b)) - base) / e for e in (eps, 100 * eps)]
    kink = ~stationary & (slopes[0] <= 0) & (slopes[1] <= 0)
    return kink, slopes[0]


def check_per_sample_minimax(
    game_cost,
    tensordict: TensorDictBase,
    *,
    history_adv: Tensor | None = None,
    adversary=None,
    grad_atol: float = 1e-4,
    grad_rtol: float = 1e-4,
    eig_atol: float = 1e-8,
    eig_rtol: float = 1e-4,
    bound_rtol: float = 1e-5,
    method: Method = "auto",
    dense_max_dim: int = 64,
    lanczos_tol: float | None = None,
    lanczos_max_iter: int = 300,
    fd_eps: float | None = None,
    probe_rtol: float = 0.1,
    seed: int = 0,
    max_listed: int = 10,
    dtype: torch.dtype | None = None,
) -> PerSampleMinimaxReport:
    """Check whether the forecaster and the per-sample best response form a local minimax point.

    Args:
        game_cost: a :class:`~robustgame.costs.GameCost` whose adversary is a per-sample one
            (``"pgd"``), or any GameCost when ``adversary`` is given. Its forecaster's trainable
            parameters are the min player; they are left as they were. Everything must be
            deterministic (eval mode, no dropout); float64 makes the check sharper.
        tensordict: the samples ``[N]`` (with ``adv_mask`` if only some rows are attacked).
        history_adv: the point's perturbed history ``[N, H, p]``; default: the adversary's
            best response, computed here (use a strong attack: many steps, restarts).
        adversary: the per-sample adversary whose box and mask define the max player (default
            ``game_cost.adversary``).
        grad_atol, grad_rtol: stationary if ‖∇‖ ≤ grad_atol + grad_rtol·‖variable‖ (θf as a
            whole, each z_i on its own, projected gradient); a coordinate at a bound counts as
            active only where its outward gradient exceeds grad_atol (weakly active ones are
            checked as free, the stricter choice).
        eig_atol, eig_rtol: as in :func:`~robustgame.solvers.equilibrium.check_equilibrium`,
            with each block's own largest |eigenvalue| as its scale.
        bound_rtol: |z| ≥ b·(1 − bound_rtol) counts as at the bound.
        method, fd_eps, probe_rtol, seed: how Hessian-vector products are taken (see
            :func:`~robustgame.solvers.equilibrium.check_equilibrium`).
        dense_max_dim: at most this many forecaster parameters: dense H_ff and S; above, Lanczos
            (``lanczos_tol``, default ``eig_rtol / 10``, and ``lanczos_max_iter``), each Schur
            product costing two Hessian-vector products and n ``[d, d]`` matrix-vector products
            with the blocks' inverses (formed once).
        max_listed: how many failing samples each list in the report names.
        dtype: run the check on a copy of the game cost (forecaster, adversary, controller) and
            of the data in this dtype, e.g. ``torch.float64`` for a float32 model: central
            differences, and the probe that validates double backward, are coarse in float32.
            Default: as given.

    Returns:
        A :class:`PerSampleMinimaxReport`; ``.verdict`` and ``.failures`` say which condition fails.

    Raises:
        InvalidInputError: the adversary is not a per-sample one (use ``check_equilibrium``).
    """
    from robustgame.adversaries.per_sample import PerSampleAdversary

    t0 = time.perf_counter()
    lanczos_tol = verdict_lanczos_tol(lanczos_tol, eig_rtol)
    if dtype is not None:
        def cast(x):
            return x if x is None else x.to(dtype) if isinstance(x, Tensor) and x.is_floating_point() else x

        game_cost = copy.deepcopy(game_cost).to(dtype)
        adversary = None if adversary is None else copy.deepcopy(adversary).to(dtype)
        tensordict = tensordict.apply(cast)
        history_adv = cast(history_adv)
    adv = game_cost.adversary if adversary is None else adversary
    if not isinstance(adv, PerSampleAdversary):
        raise InvalidInputError(
            f"check_per_sample_minimax needs a per-sample adversary (such as 'pgd'), whose box defines the max "
            f"player, got {type(adv).__name__}; for a network adversary use check_equilibrium")
    if method not in ("auto", "double_backward", "finite_difference"):
        raise InvalidInputError(f"method must be 'auto', 'double_backward' or 'finite_difference', got {method!r}")
    keys = game_cost.tensor_keys
    history = tensordict.get(keys.history).detach()
    N = history.shape[0]
    rows = game_cost.adv_rows(tensordict)
    idx = torch.arange(N, device=history.device) if rows is None else rows.nonzero().flatten()
    if idx.numel() == 0:
        raise InvalidInputError("no row is attacked (adv_mask is False everywhere): the max player has no variable")
    if history_adv is None:
        history_adv = game_cost.with_adversary(adv).perturbed_history(tensordict)
    history_adv = history_adv.detach()
    with torch.no_grad():
        x0, future = tensordict.get(keys.x0), tensordict.get(keys.future)
        _, u_true = game_cost.controller.solve(x0, future)
        cost_true = control_cost(game_cost.controller, u_true, x0, future)

    z0 = adv.to_z(history[idx], history_adv[idx])
    b = adv.box(z0)
    z = torch.maximum(torch.minimum(z0, b), -b).clone().requires_grad_(True)  # rounding of δ/σ
    n, d = z.shape[0], z.shape[1] * z.shape[2]
    fmin = td_leaves(as_param_set(game_cost.forecaster, "the forecaster's parameters"))
    if any(p.dtype != z.dtype for p in fmin):
        raise InvalidInputError(f"the forecaster's parameters and the history must share a dtype for the check, "
                                f"got {sorted({str(p.dtype) for p in fmin})} and {z.dtype}")

    def closure() -> Tensor:
        h = history.index_copy(0, idx, adv.compose(history[idx], z))
        return game_cost.terms(tensordict, h, cost_true)["total"].mean()

    orc = Oracle(closure, fmin, [z], method, fd_eps, probe_rtol, seed)
    nf = orc.n_f
    dt, dev = orc.dtype, orc.device
    notes: list[str] = []

    # -- first order ------------------------------------------------------------------------
    g_f = orc.grad[:nf]
    g_z = orc.grad[nf:].reshape(z.shape) * N  # ∂𝒥_i/∂z_i: the mean's gradient times N
    zd = z.detach()
    tol_b = bound_rtol * b
    upper, lower = zd >= b - tol_b, zd <= -b + tol_b
    pg = torch.where((upper & (g_z > 0)) | (lower & (g_z < 0)), torch.zeros_like(g_z), g_z)
    pg_norm = pg.flatten(1).norm(dim=1)
    pg_tol = grad_atol + grad_rtol * zd.flatten(1).norm(dim=1)
    stationary = pg_norm <= pg_tol
    active = ((upper & (g_z > grad_atol)) | (lower & (g_z < -grad_atol))).flatten(1)
    free = ~active
    kink, slope = _kinks(game_cost, tensordict, history, idx, adv, cost_true, zd, b, pg, pg_norm, stationary)
    pf = torch.cat([p.detach().reshape(-1) for p in fmin]).norm().item()
    gnf = g_f.norm().item()
    min_tol = grad_atol + grad_rtol * pf
    min_first = gnf <= min_tol

    # -- the per-sample blocks A_i (per-sample units), all samples at once ----------------
    # (every product asks only for the blocks it needs: Oracle.hvp_blocks)
    cols = []
    for j in range(d):
        e = torch.zeros(n, d, dtype=dt, device=dev)
        e[:, j] = 1.0
        cols.append(orc.hvp_blocks(None, e.reshape(-1), "a")[1].reshape(n, d))
    A = torch.stack(cols, dim=-1).to(torch.float64) * N
    A = 0.5 * (A + A.transpose(1, 2))
    gen = torch.Generator(device="cpu").manual_seed(seed + 3)
    probe = torch.randn(n, d, generator=gen, dtype=torch.float64).to(device=dev)
    hv = orc.hvp_blocks(None, probe.to(dt).reshape(-1), "a")[1].reshape(n, d).to(torch.float64) * N
    model = torch.einsum("nij,nj->ni", A, probe)
    block_err = ((hv - model).norm() / max(hv.norm().item(), model.norm().item(), 1e-300)).item()
    if block_err > 1e-3:
        notes.append(f"the max player's Hessian is not block-diagonal to {block_err:.1e} along a random direction: "
                     f"the samples are not independent (batch statistics?), so the per-sample blocks are approximate")
    fill = -(2.0 * A.flatten(1).norm(dim=1) + 1.0)  # below every eigenvalue of A_i^FF
    eig = torch.linalg.eigvalsh(_masked(A, free, fill))
    n_free = free.sum(dim=1)
    top = eig[:, -1]
    lowest = eig.gather(1, (d - n_free).clamp(max=d - 1).unsqueeze(1)).squeeze(1)
    scale = torch.maximum(top.abs(), lowest.abs())
    has_free = n_free > 0
    curvature_ok = ~has_free | (top < -(eig_atol + eig_rtol * scale))
    nash_ok = ~has_free | (top <= eig_atol + eig_rtol * scale)
    max_first, max_second = bool(stationary.all()), bool(curvature_ok.all())

    # -- H_ff and the Schur complement (mean units) -----------------------------------------
    Am = (A / N).to(dt)
    eye = torch.eye(d, dtype=dt, device=dev).expand(n, d, d)
    neg_free = torch.where((free.unsqueeze(-1) & free.unsqueeze(-2)), -Am, torch.zeros_like(Am))
    solve_M = torch.where(free.unsqueeze(-1), neg_free, eye)  # −A^FF on free, identity elsewhere
    inv: Tensor | None = None  # its inverse, formed once

    def block_solve(rhs: Tensor) -> Tensor:  # w_i = (−A_i^FF)⁻¹ rhs_i on free coordinates, 0 elsewhere
        # every Schur product solves with the same n small blocks: one batched inverse, then a
        # batched matrix-vector product per call (a batched solve per call took ~5 ms for 253
        # blocks [80, 80], the product a tenth of that). It is formed only when every block
        # passed curvature_ok, which bounds its condition number by about 1/eig_rtol, so the
        # inverse's products agree with solves to rounding (1e-13 relative on the paper runs)
        nonlocal inv
        if inv is None:
            inv = torch.linalg.inv(solve_M)
        rhs = torch.where(free, rhs, torch.zeros_like(rhs))
        return (inv @ rhs.unsqueeze(-1)).squeeze(-1)

    schur = None
    if nf <= dense_max_dim:
        eig_method = "dense"
        eye_f = torch.eye(nf, dtype=dt, device=dev)
        hcols = [orc.hvp(torch.cat([eye_f[j], torch.zeros(n * d, dtype=dt, device=dev)])) for j in range(nf)]
        Hff = torch.stack([h[:nf] for h in hcols], dim=1).to(torch.float64)
        Hff = 0.5 * (Hff + Hff.T)
        Bt = torch.stack([h[nf:].reshape(n, d) for h in hcols], dim=0)  # [nf, n, d]: rows of B_i
        ef = torch.linalg.eigvalsh(Hff)
        f_lo, f_hi = ef[0].item(), ef[-1].item()
        if max_second:
            W = torch.stack([block_solve(Bt[j]) for j in range(nf)], dim=0)  # [nf, n, d]
            S = Hff + torch.einsum("jnd,knd->jk", Bt.to(torch.float64), W.to(torch.float64))
            schur = torch.linalg.eigvalsh(0.5 * (S + S.T))[0].item()
    else:
        eig_method = "lanczos"

        def h_ff(v: Tensor) -> Tensor:
            return orc.hvp_blocks(v.to(dt), None, "f")[0]

        res = lanczos_extremes(h_ff, nf, device=dev, tol=lanczos_tol, max_iter=lanczos_max_iter, seed=seed,
                               ritz_vector=max_second)
        f_lo, f_hi = res.smallest, res.largest
        converged = res.converged
        if max_second:
            def s_mv(v: Tensor) -> Tensor:
                hff_v, bt_v = orc.hvp_blocks(v.to(dt), None, "fa")
                w = block_solve(bt_v.reshape(n, d))
                return hff_v + orc.hvp_blocks(None, w.reshape(-1), "f")[0]

            # S = H_ff + Σ B_i (−A_i^FF)⁻¹ B_iᵀ ⪰ H_ff: its lowest direction is near H_ff's, so Lanczos starts there
            res_s = lanczos_extremes(s_mv, nf, device=dev, tol=lanczos_tol, max_iter=lanczos_max_iter,
                                     need=("smallest",), seed=seed + 2, start=res.vector_smallest)
            schur, converged = res_s.smallest, converged and res_s.converged
        if not converged:
            notes.append("Lanczos stopped before reaching lanczos_tol; eigenvalues are approximate")
    f_scale = max(abs(f_lo), abs(f_hi))
    f_psd = f_lo >= -(eig_atol + eig_rtol * f_scale)
    schur_ok = schur is not None and schur >= -(eig_atol + eig_rtol * max(abs(schur), f_scale))
    if schur is None:
        notes.append("the Schur complement was not formed: some sample's Hessian on its free coordinates is not "
                     "negative definite")

    # -- verdicts, in words ---------------------------------------------------------------------
    failures: list[str] = []
    rows_of = idx.tolist()
    if not min_first:
        failures.append(f"the forecaster is not stationary: ‖∇θf 𝒥‖ = {gnf:.3g} > {min_tol:.3g}")
    bad = (~stationary).nonzero().flatten()
    order = bad[torch.argsort(pg_norm[bad] - pg_tol[bad], descending=True)][:max_listed]
    stat_fail = [{"sample": rows_of[i], "projected_grad_norm": pg_norm[i].item(), "tolerance": pg_tol[i].item(),
                  "slope": slope[i].item(), "kink": bool(kink[i])} for i in order.tolist()]
    for on_kink in (False, True):
        group = bad[kink[bad] == on_kink]
        if not group.numel():
            continue
        i = group[torch.argmax(pg_norm[group] - pg_tol[group])].item()
        if on_kink:
            failures.append(
                f"on {group.numel()} of {n} samples the perturbation sits on a kink of 𝒥_i (a ReLU, or a controller "
                f"constraint switching): 𝒥_i falls along its projected gradient (worst: sample {rows_of[i]}, slope "
                f"{slope[i].item():.3g} against ‖projected ∇‖ = {pg_norm[i].item():.3g}), so the smooth first-order "
                f"test does not apply there; it may be a nonsmooth maximum")
        else:
            failures.append(
                f"the perturbation is not a stationary point of 𝒥_i in its box on {group.numel()} of {n} samples "
                f"(worst: sample {rows_of[i]}, ‖projected ∇‖ = {pg_norm[i].item():.3g} > {pg_tol[i].item():.3g}); "
                f"attack with more steps or restarts")
    bad = (~curvature_ok).nonzero().flatten()
    order = bad[torch.argsort(top[bad], descending=True)][:max_listed]
    curv_fail = [{"sample": rows_of[i], "hess_max_eig": top[i].item(),
                  "tolerance": -(eig_atol + eig_rtol * scale[i].item()), "num_free": int(n_free[i])}
                 for i in order.tolist()]
    if bad.numel():
        w = curv_fail[0]
        failures.append(f"𝒥_i's Hessian on the free coordinates is not negative definite on {bad.numel()} of {n} "
                        f"samples (worst: sample {w['sample']}, largest eigenvalue {w['hess_max_eig']:.3g} over "
                        f"{w['num_free']} free coordinates): not a strict local maximum there")
    if schur is not None and not schur_ok:
        failures.append(f"the Schur complement on the free coordinates has eigenvalue {schur:.3g} < 0: the "
                        f"forecaster can still lower max_δ 𝒥 to second order")

    minimax = min_first and max_first and max_second and schur_ok
    nash = min_first and max_first and bool(nash_ok.all()) and f_psd
    return PerSampleMinimaxReport(
        game_cost=orc.game_cost, num_samples=N, num_attacked=n, per_sample_dim=d, num_min_params=nf,
        grad_norm_min=gnf, grad_norm_min_rel=gnf / pf if pf > 0 else None, param_norm_min=pf,
        min_first_order=min_first, max_first_order=max_first, max_second_order=max_second,
        num_active=int(active.sum()), num_free=int(free.sum()),
        grad_norm_max=pg_norm.max().item(),
        hess_max_eig=top[has_free].max().item() if bool(has_free.any()) else None,
        hess_min_eig=f_lo, hess_min_spectrum=[f_lo, f_hi], schur_min_eig=schur, is_local_minimax=minimax, is_local_nash=nash,
        failures=failures, max_stationarity_failures=stat_fail, max_curvature_failures=curv_fail,
        block_diagonal_error=block_err, method=orc.method, method_reason=orc.reason, eig_method=eig_method,
        tolerances={"grad_atol": grad_atol, "grad_rtol": grad_rtol, "eig_atol": eig_atol, "eig_rtol": eig_rtol,
                    "bound_rtol": bound_rtol, "lanczos_tol": lanczos_tol, "lanczos_max_iter": lanczos_max_iter,
                    "probe_rtol": probe_rtol, "fd_eps": orc.fd_h if orc.method == "finite_difference" else None},
        hvp_count=orc.count, seconds=time.perf_counter() - t0, notes=notes,
        num_kinks=int(kink.sum()),
        per_sample={"sample": idx, "projected_grad_norm": pg_norm, "kink": kink, "slope": slope, "hess_max_eig": torch.where(has_free, top, -torch.inf),
                    "num_free": n_free, "stationary": stationary, "curvature_ok": curvature_ok},
    )
