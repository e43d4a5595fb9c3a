"""Simultaneous gradient descent–ascent (design §3)."""

from __future__ import annotations

from typing import Sequence

from robustgame.registry import register
from robustgame.solvers.base import Closure, Direction, GameSolverBase, ParamsLike, check_max_steps

__all__ = ["SimultaneousGDA"]


@register("solver", "simultaneous_gda")
class SimultaneousGDA(GameSolverBase):
    """Both players step from the same point, from one evaluation of 𝒥::

        g_f, g_a = ∇θf 𝒥, ∇θa 𝒥   at (θf, θa)
        θf ← θf + D_f(g_f)         θa ← θa + D_a(−g_a)

    where D is plain gradient descent by default (``D(g) = −lr·g``), or heavy-ball momentum
    or Adam (``optimizer=``). On games whose equilibrium is a local minimax but not a local
    Nash (∇²θfθf 𝒥 ⋠ 0), simultaneous GDA with equal step sizes is repelled from it; see
    ``follow_the_ridge``.

    With ``max_steps = K > 1`` the maximiser then takes K − 1 more ascent steps on its own
    (𝒥 evaluated again before each, θf held at its new value), so it answers more closely; as
    K grows this approaches gradient descent on max_θa 𝒥, which converges to local minimax
    points that plain GDA is repelled from.

    Args:
        min_params, max_params, lr_min, lr_max, max_grad_norm: see :class:`GameSolverBase`
            (``max_params`` may be empty: the minimiser alone steps).
        optimizer: ``"sgd"`` (default), ``"momentum"`` or ``"adam"``.
        momentum: heavy-ball coefficient for ``"momentum"``; betas, eps: for ``"adam"``.
        max_steps: maximiser steps per minimiser step (default 1: plain simultaneous GDA).

    Logged per step: ``game_cost``, ``grad_norm_min``, ``grad_norm_max`` (at the common point).
    """

    def __init__(self, min_params: ParamsLike, max_params: ParamsLike, lr_min: float = 1e-2, lr_max: float = 1e-2,
                 *, optimizer: str = "sgd", momentum: float = 0.9, betas: Sequence[float] = (0.9, 0.999),
                 eps: float = 1e-8, max_steps: int = 1, max_grad_norm: float | None = None) -> None:
        super().__init__(min_params, max_params, lr_min, lr_max, max_grad_norm=max_grad_norm)
        self.max_steps = check_max_steps(max_steps)
        self.dir_min = Direction(optimizer, lr_min, momentum=momentum, betas=betas, eps=eps)
        self.dir_max = Direction(optimizer, lr_max, momentum=momentum, betas=betas, eps=eps)
        self.state.set("min", self.dir_min.init(self.min_params))
        self.state.set("max", self.dir_max.init(self.max_params))

    def step(self, closure: Closure) -> dict[str, float]:
        loss = self._evaluate(closure)
        g_min, g_max = self._grads(loss, [self.min_params, self.max_params])
        g_min, norm_min = self._clip(g_min)
        g_max, norm_max = self._clip(g_max)
        up_min = self.dir_min(g_min, self.state.get("min"))
        up_max = self.dir_max(-g_max, self.state.get("max"))  # ascent
        self._apply(self.min_params, up_min)
        self._apply(self.max_params, up_max)
        self._extra_max_steps(closure, self.max_steps - 1, self.dir_max, self.state.get("max"))
        self._count_step()
        return {"game_cost": loss.item(), "grad_norm_min": norm_min, "grad_norm_max": norm_max}
