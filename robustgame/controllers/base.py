"""The base class of every controller: problem data, input checks and the TensorDict form."""

from __future__ import annotations

from typing import Sequence

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
import torch
from torch import Tensor

from robustgame import keys
from robustgame.controllers.problem import MatrixLike, MPCProblem

__all__ = ["ControllerBase", "SolverFallbackWarning", "promote_inputs"]


class SolverFallbackWarning(UserWarning):
    """Some rows were re-solved by a fallback controller; the message counts them."""


def promote_inputs(x0: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
    """x0 and the reference with integer/bool tensors promoted to float64 (floats kept as they are)."""
    if not x0.is_floating_point():
        x0 = x0.to(torch.float64)
    if not reference.is_floating_point():
        reference = reference.to(torch.float64)
    return x0, reference


class ControllerBase(TensorDictModuleBase):
    """A differentiable MPC: ``(x0 [N, n], reference [N, F, q]) -> (x [N, F+1, n], u [N, F, m])``.

    It solves the problem of :mod:`robustgame.controllers.problem` for every batch row, and
    the result is differentiable with respect to x0 and the reference.

    Args:
        A, B, Q, R: dynamics and weights (tensors or nested lists).
        horizon: F, the number of control steps.
        u_min, u_max, x_min, x_max: optional per-channel bounds (scalars broadcast; ±inf allowed).
        Qf, C, E: terminal weight (default Q), output map (default I), exogenous input map
            (default 0).
        in_keys: ``[x0 key, reference key]``, default ``["x0", "forecast"]``.
        out_keys: ``[states key, controls key]``, default ``[("plan", "x"), ("plan", "u")]``.

    Subclassing: implement :meth:`_solve` (inputs already checked, same dtype and device as
    the problem copy it is handed); everything else is shared. Check the gradients of a new
    controller with :func:`robustgame.controllers.check_gradients`.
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
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
    ) -> None:
        super().__init__()
        self.problem = MPCProblem.create(A, B, Q, R, horizon, u_min, u_max, x_min, x_max, Qf, C, E)
        self.in_keys = list(in_keys) if in_keys is not None else [keys.X0, keys.FORECAST]
        self.out_keys = list(out_keys) if out_keys is not None else [keys.PLAN_X, keys.PLAN_U]
        if len(self.in_keys) != 2 or len(self.out_keys) != 2:
            raise ValueError(
                f"a controller reads [x0, reference] and writes [states, controls]: got in_keys="
                f"{self.in_keys}, out_keys={self.out_keys}"
            )

    #: whether the state bounds are softened (then x0 may lie outside the box); subclasses set it
    soft_state_bounds: bool = False

    @property
    def horizon(self) -> int:
        return self.problem.horizon

    def solve(self, x0: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
        """Plan from x0 ``[N, n]`` on ``reference`` ``[N, F, q]``; returns ``(x [N, F+1, n], u [N, F, m])``.

        Integer or boolean inputs are promoted to float64 (the problem's dtype), and so is the
        result: an integer plan would truncate every control to zero. Otherwise the result has
        x0's dtype.

        Raises:
            ShapeError: x0 or the reference do not match the problem.
            InvalidInputError: NaN or inf in x0 or the reference, complex inputs, or (with hard
                state bounds) x0 outside the state box; the message names the batch rows.
        """
        self.problem.check_inputs(x0, reference)
        x0, reference = promote_inputs(x0, reference)
        if not self.soft_state_bounds:
            self.problem.check_x0_in_box(x0)
        return self._solve(x0, reference)

    def _solve(self, x0: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
        raise NotImplementedError(f"{type(self).__name__} must implement _solve(x0, reference)")

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x0 = tensordict.get(self.in_keys[0])
        reference = tensordict.get(self.in_keys[1])
        x, u = self.solve(x0, reference)
        tensordict.set(self.out_keys[0], x)
        tensordict.set(self.out_keys[1], u)
        return tensordict

    def control_cost(self, u: Tensor, x0: Tensor, future: Tensor) -> Tensor:
        """J^C(u; x0, s_F) ``[N]`` under this controller's problem (see :class:`MPCProblem`)."""
        return self.problem.control_cost(u, x0, future)

    def extra_repr(self) -> str:
        p = self.problem
        return f"n={p.n}, m={p.m}, q={p.q}, horizon={p.horizon}, bounds={p.has_bounds}"
