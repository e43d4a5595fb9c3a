"""First- and second-order checks of a candidate equilibrium of ``min_θf max_θa 𝒥`` (design §2).

At a point (θf, θa) with H the Hessian of 𝒥, split into blocks H_ff, H_fa = H_afᵀ, H_aa:

* first order: ‖∇θf 𝒥‖ ≈ 0 and ‖∇θa 𝒥‖ ≈ 0 (absolute, and relative to the parameter norms);
* local Nash: stationary, H_ff ⪰ 0 and H_aa ⪯ 0 (neither player gains by moving alone);
* local minimax (Stackelberg, the maximiser answers the minimiser): stationary, H_aa ≺ 0 and
  the Schur complement S = H_ff − H_fa H_aa⁻¹ H_af ⪰ 0.

Every local Nash point with H_aa ≺ 0 is a local minimax point; the converse fails when H_ff
has a negative direction that the maximiser's answer makes unprofitable (S ⪰ 0 although
H_ff ⋡ 0), which is common in these games.

Hessians are never formed for large problems: extreme eigenvalues come from Lanczos (with
full re-orthogonalisation, :func:`~robustgame.solvers._hvp.lanczos_extremes`) on
Hessian-vector products, and S
is applied with an inner conjugate-gradient solve of ``(−H_aa) w = H_af v``. Products come
from double backward where the closure supports it, from central differences of gradients
where it does not; ``method="auto"`` finds out which (see :func:`check_equilibrium`). Small
problems (at most ``dense_max_dim`` parameters in all) are checked on the dense Hessian.

A max player that is a per-sample perturbation in a box (the ``"pgd"`` adversary) is checked
by :func:`~robustgame.solvers.per_sample_equilibrium.check_per_sample_minimax` (re-exported here).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import torch
from torch import Tensor

from robustgame.errors import InvalidInputError
from robustgame.solvers._hvp import LanczosResult, conjugate_gradient, lanczos_extremes, verdict_lanczos_tol
from robustgame.solvers._oracle import Method, Oracle, json_safe
from robustgame.solvers.base import Closure, ParamsLike, as_param_set, td_leaves
from robustgame.solvers.per_sample_equilibrium import PerSampleMinimaxReport, check_per_sample_minimax

__all__ = ["EquilibriumReport", "check_equilibrium", "PerSampleMinimaxReport", "check_per_sample_minimax"]


@dataclass
class EquilibriumReport:
    """The result of :func:`check_equilibrium`. Eigenvalues are of the Hessian of 𝒥.

    Attributes:
        game_cost: 𝒥 at the point.
        grad_norm_min, grad_norm_max: ‖∇θf 𝒥‖, ‖∇θa 𝒥‖.
        grad_norm_min_rel, grad_norm_max_rel: the same divided by ‖θf‖, ‖θa‖ (None if a norm is 0).
        param_norm_min, param_norm_max: ‖θf‖, ‖θa‖.
        hess_min_eig: smallest eigenvalue of H_ff (must be ≥ 0 for a local Nash).
        hess_max_eig: largest eigenvalue of H_aa (must be ≤ 0 for a local Nash, < 0 for minimax).
        hess_min_spectrum, hess_max_spectrum: [smallest, largest] eigenvalue of H_ff and of H_aa.
        schur_min_eig: smallest eigenvalue of S = H_ff − H_fa H_aa⁻¹ H_af (None when H_aa ⊀ 0).
        first_order: both gradient norms within tolerance.
        is_local_nash, is_local_minimax: the verdicts (see the module docstring).
        verdict: the two verdicts in words, e.g. ``"not a local Nash, local minimax"``.
        method: how Hessian-vector products were computed: ``"double_backward"`` or
            ``"finite_difference"``; method_reason: why.
        eig_method: ``"dense"`` (full Hessian, small problems) or ``"lanczos"``.
        tolerances: the tolerances used (see :func:`check_equilibrium`).
        num_min_params, num_max_params: sizes of θf and θa.
        hvp_count: Hessian-vector products used; seconds: wall time.
        lanczos_converged: False if Lanczos stopped at its iteration cap before its tolerance
            (the values are then approximate: the smallest is an upper bound, the largest a lower one).
        cg_max_residual: the largest relative residual of the inner CG solves (Schur operator).
        notes: anything the reader should know (non-convergence, fallbacks).
    """

    game_cost: float
    grad_norm_min: float
    grad_norm_max: float
    grad_norm_min_rel: float | None
    grad_norm_max_rel: float | None
    param_norm_min: float
    param_norm_max: float
    hess_min_eig: float
    hess_max_eig: float
    hess_min_spectrum: list[float]
    hess_max_spectrum: list[float]
    schur_min_eig: float | None
    first_order: bool
    is_local_nash: bool
    is_local_minimax: bool
    method: str
    method_reason: str
    eig_method: str
    tolerances: dict[str, float]
    num_min_params: int
    num_max_params: int
    hvp_count: int = 0
    seconds: float = 0.0
    lanczos_converged: bool = True
    cg_max_residual: float | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        nash = "local Nash" if self.is_local_nash else "not a local Nash"
        minimax = "local minimax" if self.is_local_minimax else "not a local minimax"
        text = f"{nash}, {minimax}"
        return text if self.first_order else text + " (not a stationary point)"

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (non-finite floats become None), with ``verdict`` added."""
        out = {k: json_safe(v) for k, v in asdict(self).items()}
        out["verdict"] = self.verdict
        return out

    def __str__(self) -> str:
        schur = "n/a" if self.schur_min_eig is None else f"{self.schur_min_eig:.4g}"
        return (f"EquilibriumReport: {self.verdict}\n"
                f"  𝒥 = {self.game_cost:.6g}; ‖∇f‖ = {self.grad_norm_min:.3g}, ‖∇a‖ = {self.grad_norm_max:.3g}\n"
                f"  eig(H_ff) ∈ [{self.hess_min_spectrum[0]:.4g}, {self.hess_min_spectrum[1]:.4g}], "
                f"eig(H_aa) ∈ [{self.hess_max_spectrum[0]:.4g}, {self.hess_max_spectrum[1]:.4g}], "
                f"min eig(S) = {schur}\n"
                f"  {self.num_min_params} + {self.num_max_params} parameters, {self.method} ({self.eig_method}), "
                f"{self.hvp_count} Hessian-vector products, {self.seconds:.2f} s")


# -- eigenvalues ------------------------------------------------------------------------------
def _ok_psd(lo: float, scale: float, atol: float, rtol: float) -> bool:
    return lo >= -(atol + rtol * scale)


def check_equilibrium(
    closure: Closure,
    min_params: ParamsLike,
    max_params: ParamsLike,
    *,
    grad_atol: float = 1e-4,
    grad_rtol: float = 1e-4,
    eig_atol: float = 1e-8,
    eig_rtol: float = 1e-4,
    method: Method = "auto",
    dense_max_dim: int = 64,
    lanczos_tol: float | None = None,
    lanczos_max_iter: int = 300,
    schur_max_iter: int = 100,
    cg_tol: float | None = None,
    cg_max_iter: int | None = None,
    fd_eps: float | None = None,
    probe_rtol: float = 0.1,
    seed: int = 0,
) -> EquilibriumReport:
    """Check whether the current parameters are a local Nash and/or a local minimax point.

    Args:
        closure: re-evaluates the scalar 𝒥 (no ``backward`` inside). It must be deterministic:
            the same parameters give the same value (fixed batch, no dropout).
        min_params, max_params: the minimiser's and maximiser's parameters (list of tensors,
            TensorDict such as ``TensorDict.from_module(m)``, or module). They are left as they were.
        grad_atol, grad_rtol: a player is stationary if ``‖∇𝒥‖ ≤ grad_atol + grad_rtol·‖θ‖``.
        eig_atol, eig_rtol: an eigenvalue λ of a block counts as ≥ 0 if
            ``λ ≥ −(eig_atol + eig_rtol·s)``, with s the block's largest |eigenvalue|; H_aa ≺ 0
            needs its largest eigenvalue below ``−(eig_atol + eig_rtol·s)``.
        method: ``"auto"`` (default), ``"double_backward"`` or ``"finite_difference"``. Auto uses
            double backward if it runs and one product along a random direction agrees with
            central differences (to ``probe_rtol``, or to within the central differences' own
            spread between two step sizes); otherwise central differences. Central differences
            of a ReLU network's gradients straddle its kinks, and in float32 their steps are
            large: for a finite-difference check prefer float64.
        dense_max_dim: at most this many parameters in all: build the full Hessian (one product
            per parameter) and use dense eigensolvers; above it, Lanczos.
        lanczos_tol, lanczos_max_iter: Lanczos stops when the Ritz residual bound of the wanted
            end is below ``lanczos_tol`` times the operator's largest |Ritz value| (default
            ``eig_rtol / 10``: each eigenvalue to a tenth of the verdict's tolerance), or after
            ``lanczos_max_iter`` products.
        schur_max_iter: the Lanczos cap for the Schur complement, whose every product costs an
            inner CG solve (so at most ``schur_max_iter · (cg_max_iter + 2)`` products there).
        cg_tol, cg_max_iter: inner CG for H_aa⁻¹ in the Schur operator (defaults: relative
            residual 0.1·sqrt(eps) of the dtype, at most ``min(n_a + 10, 200)`` iterations).
        fd_eps: central-difference step (parameter-space length); default ``eps^(1/3)·max(1, rms θ)``.
        seed: seeds the Lanczos start vectors and the probe direction (reproducible reports).

    Returns:
        An :class:`EquilibriumReport`.

    Example::

        >>> x, y = torch.zeros(1, requires_grad=True), torch.zeros(1, requires_grad=True)
        >>> r = check_equilibrium(lambda: (-3 * x**2 - y**2 + 4 * x * y).sum(), [x], [y])
        >>> r.verdict
        'not a local Nash, local minimax'
    """
    if method not in ("auto", "double_backward", "finite_difference"):
        raise InvalidInputError(f"method must be 'auto', 'double_backward' or 'finite_difference', got {method!r}")
    lanczos_tol = verdict_lanczos_tol(lanczos_tol, eig_rtol)
    t0 = time.perf_counter()
    fmin = td_leaves(as_param_set(min_params, "min_params"))
    amax = td_leaves(as_param_set(max_params, "max_params"))
    dtypes = {t.dtype for t in fmin + amax}
    if len(dtypes) != 1:
        raise InvalidInputError(f"all parameters must share one dtype for the check, got {sorted(map(str, dtypes))}")
    orc = Oracle(closure, fmin, amax, method, fd_eps, probe_rtol, seed)
    nf, na = orc.n_f, orc.n_a
    notes: list[str] = []

    g_f, g_a = orc.grad[:nf], orc.grad[nf:]
    pf = torch.cat([p.detach().reshape(-1) for p in fmin]).norm().item()
    pa = torch.cat([p.detach().reshape(-1) for p in amax]).norm().item()
    gnf, gna = g_f.norm().item(), g_a.norm().item()
    first_order = gnf <= grad_atol + grad_rtol * pf and gna <= grad_atol + grad_rtol * pa

    dev, dt = orc.device, orc.dtype
    cg_cap = cg_max_iter if cg_max_iter is not None else min(na + 10, 200)
    if cg_tol is None:
        cg_tol = 0.1 * float(torch.finfo(dt).eps) ** 0.5
    cg_worst = [0.0]
    converged = True

    if nf + na <= dense_max_dim:
        eig_method = "dense"
        eye = torch.eye(nf + na, dtype=dt, device=dev)
        H = torch.stack([orc.hvp(eye[i]) for i in range(nf + na)], dim=1).to(torch.float64)
        H = 0.5 * (H + H.T)  # products are exact up to rounding; symmetrise before eigvalsh
        Hff, Hfa, Haa = H[:nf, :nf], H[:nf, nf:], H[nf:, nf:]
        ef, ea = torch.linalg.eigvalsh(Hff), torch.linalg.eigvalsh(Haa)
        f_lo, f_hi, a_lo, a_hi = ef[0].item(), ef[-1].item(), ea[0].item(), ea[-1].item()

        def schur_min() -> float:
            S = Hff - Hfa @ torch.linalg.solve(Haa, Hfa.T)
            return torch.linalg.eigvalsh(0.5 * (S + S.T))[0].item()
    else:
        eig_method = "lanczos"

        # each product asks only for the blocks it needs (see Oracle.hvp_blocks)
        def h_ff(v: Tensor) -> Tensor:
            return orc.hvp_blocks(v, None, "f")[0]

        def h_aa(v: Tensor) -> Tensor:
            return orc.hvp_blocks(None, v, "a")[1]

        def block(fn: Callable[[Tensor], Tensor], dim: int, s: int, need: tuple[str, ...] = ("smallest", "largest"),
                  max_iter: int = lanczos_max_iter, **kwargs) -> LanczosResult:
            return lanczos_extremes(lambda v: fn(v.to(dt)), dim, device=dev, tol=lanczos_tol,
                                    max_iter=max_iter, need=need, seed=seed + s, **kwargs)

        res_f = block(h_ff, nf, 0, ritz_vector=True)  # its lowest Ritz vector starts the Schur run
        res_a = block(h_aa, na, 1)
        f_lo, f_hi, a_lo, a_hi = res_f.smallest, res_f.largest, res_a.smallest, res_a.largest
        converged = res_f.converged and res_a.converged

        def schur_min() -> float:
            nonlocal converged

            def s_mv(v: Tensor) -> Tensor:
                hff_v, haf_v = orc.hvp_blocks(v, None, "fa")
                # w = (−H_aa)⁻¹ H_af v, so S v = H_ff v − H_fa H_aa⁻¹ H_af v = H_ff v + H_fa w
                cg = conjugate_gradient(lambda z: -h_aa(z), haf_v, lambda x, y: (x * y).sum(), tol=cg_tol,
                                        max_iter=cg_cap)
                cg_worst[0] = max(cg_worst[0], cg.residual)
                return hff_v + orc.hvp_blocks(None, cg.x, "f")[0]

            # S = H_ff + H_fa (−H_aa)⁻¹ H_af ⪰ H_ff: its lowest direction is near H_ff's
            res_s = block(s_mv, nf, 2, need=("smallest",), max_iter=schur_max_iter, start=res_f.vector_smallest)
            converged = converged and res_s.converged
            return res_s.smallest

    f_scale = max(abs(f_lo), abs(f_hi))
    a_scale = max(abs(a_lo), abs(a_hi))
    nash2 = _ok_psd(f_lo, f_scale, eig_atol, eig_rtol) and _ok_psd(-a_hi, a_scale, eig_atol, eig_rtol)
    aa_strict = a_hi < -(eig_atol + eig_rtol * a_scale)
    schur = None
    minimax2 = False
    if aa_strict:
        schur = schur_min()
        s_scale = max(abs(schur), f_scale)
        minimax2 = _ok_psd(schur, s_scale, eig_atol, eig_rtol)
    else:
        notes.append("H_aa is not negative definite, so the Schur complement (local minimax test) was not formed")
    if not converged:
        notes.append("Lanczos stopped before reaching lanczos_tol; eigenvalues are approximate")
    if eig_method == "lanczos" and schur is not None and cg_worst[0] > max(cg_tol, 1e-6) * 10:
        notes.append(f"inner CG reached only a relative residual of {cg_worst[0]:.1e}; raise cg_max_iter")

    return EquilibriumReport(
        game_cost=orc.game_cost,
        grad_norm_min=gnf,
        grad_norm_max=gna,
        grad_norm_min_rel=gnf / pf if pf > 0 else None,
        grad_norm_max_rel=gna / pa if pa > 0 else None,
        param_norm_min=pf,
        param_norm_max=pa,
        hess_min_eig=f_lo,
        hess_max_eig=a_hi,
        hess_min_spectrum=[f_lo, f_hi],
        hess_max_spectrum=[a_lo, a_hi],
        schur_min_eig=schur,
        first_order=first_order,
        is_local_nash=first_order and nash2,
        is_local_minimax=first_order and minimax2,
        method=orc.method,
        method_reason=orc.reason,
        eig_method=eig_method,
        tolerances={"grad_atol": grad_atol, "grad_rtol": grad_rtol, "eig_atol": eig_atol, "eig_rtol": eig_rtol,
                    "lanczos_tol": lanczos_tol, "lanczos_max_iter": lanczos_max_iter,
                    "schur_max_iter": schur_max_iter, "cg_tol": cg_tol, "cg_max_iter": cg_cap,
                    "probe_rtol": probe_rtol,
                    "fd_eps": orc.fd_h if orc.method == "finite_difference" else None},
        num_min_params=nf,
        num_max_params=na,
        hvp_count=orc.count,
        seconds=time.perf_counter() - t0,
        lanczos_converged=converged,
        cg_max_residual=cg_worst[0] if eig_method == "lanczos" and schur is not None else None,
        notes=notes,
    )
