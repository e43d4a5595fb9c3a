"""Alternating Adam, the paper's solver (design §3)."""

from __future__ import annotations

from typing import Sequence

from robustgame.registry import register
from robustgame.solvers.base import Closure, Direction, GameSolverBase, ParamsLike, check_max_steps

__all__ = ["AlternatingAdam"]


@register("solver", "alternating_adam")
class AlternatingAdam(GameSolverBase):
    """One Adam step for the minimiser, then (𝒥 evaluated again) Adam steps for the maximiser.

    With θf the min and θa the max parameters, one :meth:`step` does::

        g_f = ∇θf 𝒥(θf, θa);                θf ← θf + Adam_f(g_f)       (descent)
        repeat max_steps times:
            g_a = ∇θa 𝒥(θf, θa)  (new θf);   θa ← θa + Adam_a(−g_a)      (ascent)

    so the maximiser always answers the minimiser's latest move (paper, §IV-A).

    Args:
        min_params, max_params, lr_min, lr_max, max_grad_norm: see :class:`GameSolverBase`.
        betas, eps: Adam's moment decay rates and denominator guard (shared by both players).
        max_steps: maximiser steps per minimiser step (default 1, the paper's).

    Logged per step: ``game_cost`` (𝒥 before the step), ``game_cost_after_min`` (𝒥 after the
    minimiser's step, at which the maximiser's gradient is taken), ``grad_norm_min``,
    ``grad_norm_max`` (the gradients each player's first update used, before clipping).
    Without max parameters (a per-sample adversary answers inside the closure) a step is one
    Adam step of the minimiser; ``grad_norm_max`` is 0 and 𝒥 is not evaluated again.
    """

    def __init__(self, min_params: ParamsLike, max_params: ParamsLike, lr_min: float = 1e-3, lr_max: float = 1e-3,
                 *, betas: Sequence[float] = (0.9, 0.999), eps: float = 1e-8, max_steps: int = 1,
                 max_grad_norm: float | None = None) -> None:
        super().__init__(min_params, max_params, lr_min, lr_max, max_grad_norm=max_grad_norm)
        self.max_steps = check_max_steps(max_steps)
        self.dir_min = Direction("adam", lr_min, betas=betas, eps=eps)
        self.dir_max = Direction("adam", lr_max, betas=betas, eps=eps)
        self.state.set("min", self.dir_min.init(self.min_params))
        self.state.set("max", self.dir_max.init(self.max_params))

    def step(self, closure: Closure) -> dict[str, float]:
        loss = self._evaluate(closure)
        (g_min,) = self._grads(loss, [self.min_params])
        g_min, norm_min = self._clip(g_min)
        self._apply(self.min_params, self.dir_min(g_min, self.state.get("min")))
        log = {"game_cost": loss.item(), "grad_norm_min": norm_min}
        if not self.has_max_player:
            log["grad_norm_max"] = 0.0
            self._count_step()
            return log
        for k in range(self.max_steps):
            loss = self._evaluate(closure)
            (g_max,) = self._grads(loss, [self.max_params])
            g_max, norm_max = self._clip(g_max)
            self._apply(self.max_params, self.dir_max(-g_max, self.state.get("max")))  # ascent
            if k == 0:
                log["game_cost_after_min"] = loss.item()
                log["grad_norm_max"] = norm_max
        self._count_step()
        return log
