"""``lq_tracking``: the unconstrained MPC problem in closed form."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import torch
from tensordict.utils import NestedKey
from torch import Tensor

from robustgame.controllers._condensed import CondensedQP
from robustgame.controllers.base import ControllerBase
from robustgame.controllers.problem import MPCProblem
from robustgame.errors import ConfigError
from robustgame.registry import register

__all__ = ["LQTracking"]


@register("controller", "lq_tracking")
class LQTracking(ControllerBase):
    """The problem of :mod:`robustgame.controllers.problem` without bounds, solved exactly.

    Condensed to ``min ½ UᵀHU + gᵀU`` with g linear in (x0, reference) (see
    :mod:`robustgame.controllers._condensed`), the solution is ``U = −H⁻¹g``. H is the same
    for every row, so one Cholesky factorisation, done once here, gives the gains
    ``U = Kx x0 + Kr Rf``; a batch then costs two matrix products. The map is linear, so
    autograd differentiates it exactly. Computed in float64; returned in the input dtype.

    Args: those of :class:`~robustgame.controllers.base.ControllerBase`; every bound must be
    ``None`` or ±inf (use ``mpc_qp`` or ``mpc_cvxpylayers`` for a constrained problem).

    Raises:
        ConfigError: a finite bound was given.
    """

    def __init__(
        self,
        problem: MPCProblem | Mapping[str, Any] | None = None,
        *,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        **fields: Any,
    ) -> None:
        super().__init__(problem, in_keys=in_keys, out_keys=out_keys, **fields)
        p = self.problem
        if p.has_bounds:
            given = [
                name
                for name in ("u_min", "u_max", "x_min", "x_max")
                if torch.isfinite(getattr(p, name)).any()
            ]
            raise ConfigError(
                f"lq_tracking solves the unconstrained problem, but finite bounds were given for "
                f"{', '.join(given)}; drop them or use the 'mpc_qp' or 'mpc_cvxpylayers' controller"
            )
        self.qp = CondensedQP.build(p)
        L = torch.linalg.cholesky(self.qp.H)  # the one factorisation the whole batch shares
        # gains of the decision vector (the controls, unless the predictions are pre-stabilised)
        self.register_buffer("K_x0", -torch.cholesky_solve(self.qp.Gx, L), persistent=False)
        self.register_buffer("K_ref", -torch.cholesky_solve(self.qp.Gr, L), persistent=False)

    def _solve(self, x0: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
        p = self.problem
        dtype = x0.dtype
        x0_ = x0.to(torch.float64)
        ref = reference.to(torch.float64).flatten(1)
        z = x0_ @ self.K_x0.T + ref @ self.K_ref.T
        x = self.qp.states(x0_, ref, z)
        U = self.qp.controls(x0_, ref, z)
        return x.to(dtype), U.reshape(-1, p.horizon, p.m).to(dtype)
