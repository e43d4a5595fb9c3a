"""Follow-the-ridge (Wang, Zhang & Ba, ICLR 2020; design §3)."""

from __future__ import annotations

from typing import Sequence

from tensordict import TensorDict

from robustgame.errors import InvalidInputError, SolverFailedError
from robustgame.registry import register
from robustgame.solvers._hvp import conjugate_gradient, hvp_double_backward
from robustgame.solvers.base import (
    Closure,
    Direction,
    GameSolverBase,
    ParamsLike,
    td_dot,
    td_from_leaves,
    td_leaves,
    td_norm,
    td_zeros_like,
    check_max_steps,
)

__all__ = ["FollowTheRidge"]


@register("solver", "follow_the_ridge")
class FollowTheRidge(GameSolverBase):
    """Simultaneous steps plus a correction that keeps the maximiser on the ridge.

    The ridge is the curve θa*(θf) of the maximiser's best responses, where ∇θa 𝒥 = 0. Its
    slope is ``dθa*/dθf = −(∇²aa)⁻¹ ∇²af``, so when the minimiser moves by Δf the maximiser
    follows by ``−(∇²aa)⁻¹ ∇²af Δf`` on top of its own gradient step. With plain gradient steps
    (the default, Δf = −η_f ∇f 𝒥) one step is::

        θf ← θf − η_f ∇f 𝒥
        θa ← θa + η_a ∇a 𝒥 + η_f (∇²aa)⁻¹ ∇²af ∇f 𝒥

    all derivatives at the same point. ``∇²af Δf`` is one Hessian-vector product (double
    backward); the solve uses damped conjugate gradients on ``(−∇²aa + δ I) z = ∇²af Δf``
    (positive definite near a strict local maximum in θa), warm-started from the previous
    step's solution; no Hessian is ever formed. With another ``optimizer`` Δf is that
    optimizer's step. At a local minimax point (design §2) the iteration is attracted for small
    enough steps, also where simultaneous GDA is repelled.

    Args:
        min_params, max_params, lr_min, lr_max, max_grad_norm: see :class:`GameSolverBase`
            (``max_params`` may be empty: then a step is the minimiser's own step, no correction).
        optimizer: ``"sgd"`` (default), ``"momentum"`` or ``"adam"`` for both players' own steps.
        max_steps: K ≥ 1 (default 1); K − 1 further plain ascent steps of the maximiser follow
            each ridge step (𝒥 evaluated again before each), as in ``simultaneous_gda``.
        damping: δ ≥ 0 added to −∇²aa (keeps the solve bounded where ∇²aa is near singular).
        cg_max_iter, cg_tol: CG iteration cap and relative residual target.
        warm_start: start CG from the previous solution (kept in the solver's state).
        on_negative_curvature: what to do when CG finds that −∇²aa + δI is not positive definite
            (θa is not at a strict local maximum, so the ridge is not defined there): ``"drop"``
            (default) takes that step without the correction; ``"truncate"`` uses CG's iterate
            so far (Steihaug's truncated solve).

    Logged per step: ``game_cost``, ``grad_norm_min``, ``grad_norm_max``, ``cg_residual``
    (‖b − A z‖/‖b‖ of the correction z used; 1.0 when it was dropped), ``cg_iterations``,
    ``cg_negative_curvature`` (1.0 if CG met a direction where −∇²aa + δI is not positive
    definite), ``correction_dropped`` (1.0 when the correction was dropped for that reason),
    ``correction_norm``.

    Raises:
        SolverFailedError: the closure is not twice differentiable (the message says what to do).

    References:
        Y. Wang, G. Zhang, J. Ba. "On Solving Minimax Optimization Locally: A Follow-the-Ridge
        Approach." ICLR 2020.
    """

    def __init__(self, min_params: ParamsLike, max_params: ParamsLike, lr_min: float = 1e-2, lr_max: float = 1e-2,
                 *, optimizer: str = "sgd", momentum: float = 0.9, betas: Sequence[float] = (0.9, 0.999),
                 eps: float = 1e-8, damping: float = 1e-4, cg_max_iter: int = 20, cg_tol: float = 1e-6,
                 warm_start: bool = True, on_negative_curvature: str = "drop", max_steps: int = 1,
                 max_grad_norm: float | None = None) -> None:
        super().__init__(min_params, max_params, lr_min, lr_max, max_grad_norm=max_grad_norm)
        self.max_steps = check_max_steps(max_steps)
        if not damping >= 0:
            raise InvalidInputError(f"damping must be ≥ 0, got {damping!r}")
        if not isinstance(cg_max_iter, int) or cg_max_iter < 1:
            raise InvalidInputError(f"cg_max_iter must be a positive integer, got {cg_max_iter!r}")
        if not cg_tol > 0:
            raise InvalidInputError(f"cg_tol must be > 0, got {cg_tol!r}")
        if on_negative_curvature not in ("drop", "truncate"):
            raise InvalidInputError(
                f"on_negative_curvature must be 'drop' or 'truncate', got {on_negative_curvature!r}")
        self.damping, self.cg_max_iter, self.cg_tol, self.warm_start = float(damping), cg_max_iter, cg_tol, warm_start
        self.on_negative_curvature = on_negative_curvature
        self.dir_min = Direction(optimizer, lr_min, momentum=momentum, betas=betas, eps=eps)
        self.dir_max = Direction(optimizer, lr_max, momentum=momentum, betas=betas, eps=eps)
        self.state.set("min", self.dir_min.init(self.min_params))
        self.state.set("max", self.dir_max.init(self.max_params))
        self.state.set("cg_solution", td_zeros_like(self.max_params))

    def step(self, closure: Closure) -> dict[str, float]:
        loss = self._evaluate(closure)
        if not self.has_max_player:  # nothing to keep on a ridge: the minimiser's own step
            (g_min,) = self._grads(loss, [self.min_params])
            g_min, norm_min = self._clip(g_min)
            self._apply(self.min_params, self.dir_min(g_min, self.state.get("min")))
            self._count_step()
            return {"game_cost": loss.item(), "grad_norm_min": norm_min, "grad_norm_max": 0.0,
                    "cg_residual": 0.0, "cg_iterations": 0.0, "cg_negative_curvature": 0.0,
                    "correction_dropped": 0.0, "correction_norm": 0.0}
        try:
            g_min, g_max = self._grads(loss, [self.min_params, self.max_params], create_graph=True)
        except RuntimeError as exc:
            raise SolverFailedError(
                f"follow_the_ridge needs second derivatives of the closure, but its double backward failed: "
                f"{exc}. Make every op twice differentiable (a controller with exact second derivatives, no "
                f"cuDNN RNNs), or use alternating_adam / simultaneous_gda.") from exc
        max_leaves = td_leaves(self.max_params)
        g_max_leaves = td_leaves(g_max)
        if not any(g.requires_grad for g in g_max_leaves):
            raise SolverFailedError(
                "follow_the_ridge: ∇θa 𝒥 carries no graph, so ∇²aa 𝒥 is zero (𝒥 linear in max_params) "
                "or the closure's backward is not differentiable; the ridge correction needs an invertible ∇²aa. "
                "Use simultaneous_gda or alternating_adam here.")

        gd_min, norm_min = self._clip(g_min.detach())
        gd_max, norm_max = self._clip(g_max.detach())
        up_min = self.dir_min(gd_min, self.state.get("min"))
        up_max = self.dir_max(-gd_max, self.state.get("max"))

        # rhs b = ∇²af Δf = ∂/∂θa ⟨∇θf 𝒥, Δf⟩
        b = td_from_leaves(self.max_params, hvp_double_backward(td_leaves(g_min), max_leaves, td_leaves(up_min)))

        def matvec(z: TensorDict) -> TensorDict:  # (−∇²aa + δ I) z
            h = td_from_leaves(self.max_params, hvp_double_backward(g_max_leaves, max_leaves, td_leaves(z)))
            return z * self.damping - h

        warm = self.state.get("cg_solution")
        x0 = warm.clone() if self.warm_start and td_norm(warm).item() > 0 else None
        cg = conjugate_gradient(matvec, b, td_dot, x0=x0, tol=self.cg_tol, max_iter=self.cg_max_iter)
        correction = cg.x  # z ≈ −(∇²aa)⁻¹ ∇²af Δf
        dropped = cg.negative_curvature and self.on_negative_curvature == "drop"
        if dropped:
            # off the region where θa is a strict local maximiser the ridge is not defined, and a
            # truncated solve can point anywhere (even downhill for the maximiser): plain step
            correction = td_zeros_like(self.max_params)
        # relative residual of the correction actually used (CG's recurrence: no extra product)
        residual = 1.0 if dropped else cg.residual
        del g_min, g_max, g_max_leaves  # free the double-backward graph before moving the parameters

        self._apply(self.min_params, up_min)
        self._apply(self.max_params, up_max + correction)
        warm.copy_(correction.detach())
        self._extra_max_steps(closure, self.max_steps - 1, self.dir_max, self.state.get("max"))
        self._count_step()
        return {"game_cost": loss.item(), "grad_norm_min": norm_min, "grad_norm_max": norm_max,
                "cg_residual": float(residual), "cg_iterations": float(cg.iterations),
                "cg_negative_curvature": float(cg.negative_curvature), "correction_dropped": float(dropped),
                "correction_norm": td_norm(correction).item()}
