"""The base class of every controller: problem data, input checks and the TensorDict form."""

from __future__ import annotations

import inspect
from typing import Any, Mapping, Sequence

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey
import torch
from torch import Tensor

from robustgame import keys
from robustgame.controllers.problem import FIELDS, MatrixLike, MPCProblem
from robustgame.errors import InvalidInputError

__all__ = ["ControllerBase", "SolverFallbackWarning", "as_problem", "promote_inputs"]

_REQUIRED = ("A", "B", "Q", "R", "horizon")


def as_problem(problem: Any, fields: Mapping[str, Any], owner: str = "controller") -> MPCProblem:
    """An :class:`MPCProblem` from a problem, a mapping of its fields, or the fields themselves.

    Raises:
        ConfigError: an unknown field name (with close suggestions).
        InvalidInputError: both a problem and fields, a required field missing, or a problem of
            the wrong type.
    """
    if isinstance(problem, MPCProblem):
        if fields:
            raise InvalidInputError(f"{owner}: pass either an MPCProblem or its fields, not both (got a problem "
                                    f"and {sorted(fields)})")
        return problem
    if problem is not None and not isinstance(problem, Mapping):
        raise InvalidInputError(f"{owner}: problem must be an MPCProblem or a mapping of its fields, got "
                                f"{type(problem).__name__}; pass the fields by keyword (A=..., B=..., ...)")
    data = dict(problem or {})
    both = sorted(set(data) & set(fields))
    if both:
        raise InvalidInputError(f"{owner}: {both} given both in problem and as keywords")
    data.update(fields)
    from robustgame.registry import check_config_keys

    check_config_keys(data, list(FIELDS), f"the MPC problem of {owner}")
    missing = [k for k in _REQUIRED if data.get(k) is None]
    if missing:
        raise InvalidInputError(f"{owner}: the MPC problem needs {', '.join(missing)} (see MPCProblem.create)")
    return MPCProblem.create(**data)


def _signature(cls: type) -> inspect.Signature:
    """``(problem=None, *, A, B, .., E, <the class's own options>)``: what ``make`` checks names against."""
    P = inspect.Parameter
    params = [P("problem", P.POSITIONAL_OR_KEYWORD, default=None)]
    params += [P(name, P.KEYWORD_ONLY, default=None) for name in FIELDS]
    own = list(inspect.signature(cls.__init__).parameters.values())[1:]
    params += [p.replace(kind=P.KEYWORD_ONLY) for p in own
               if p.name != "problem" and p.name not in FIELDS and p.kind not in (P.VAR_KEYWORD, P.VAR_POSITIONAL)]
    return inspect.Signature(params)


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

    The problem is given once: as an :class:`~robustgame.controllers.problem.MPCProblem`, as a
    mapping of its fields, or as the fields themselves by keyword (what ``make`` and the
    configuration files do). Every controller accepts the same fields, declared once in
    :data:`~robustgame.controllers.problem.FIELDS`; ``inspect.signature`` (and so ``make``'s check
    of misspelt arguments) lists them beside the controller's own options.

    Args:
        problem: an ``MPCProblem`` or a mapping of its fields (optional).
        A, B, Q, R, horizon, u_min, u_max, x_min, x_max, Qf, C, E: the fields, by keyword
            (:meth:`MPCProblem.create <robustgame.controllers.problem.MPCProblem.create>`):
            dynamics and weights, F, optional per-channel bounds (scalars broadcast; ±inf
            allowed), terminal weight (default Q), output map (default I), exogenous input map
            (default 0).
        in_keys: ``[x0 key, reference key]``, default ``["x0", "forecast"]``.
        out_keys: ``[states key, controls key]``, default ``[("plan", "x"), ("plan", "u")]``.

    Subclassing: implement :meth:`_solve` (inputs already checked, same dtype and device as
    the problem copy it is handed); everything else is shared. A subclass with options of its
    own takes ``(problem=None, *, <options>, in_keys=None, out_keys=None, **fields)`` and passes
    ``problem`` and ``fields`` on. Check the gradients of a new controller with
    :func:`robustgame.controllers.check_gradients`.

    Called with keywords instead of a TensorDict, ``controller(x0=..., forecast=...)`` returns
    ``(x, u)`` (tensordict's ``dispatch``).
    """

    def __init__(
        self,
        problem: MPCProblem | Mapping[str, Any] | None = None,
        *,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        **fields: MatrixLike | int | None,
    ) -> None:
        super().__init__()
        self.problem = as_problem(problem, fields, type(self).__name__)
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

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.__signature__ = _signature(cls)

    @dispatch(auto_batch_size=False)  # also callable as controller(x0=t, forecast=t) -> (x, u)
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x0 = tensordict.get(self.in_keys[0])
        reference = tensordict.get(self.in_keys[1])
        x, u = self.solve(x0, reference)
        tensordict.set(self.out_keys[0], x)
        tensordict.set(self.out_keys[1], u)
        return tensordict

    def control_cost(self, u: Tensor, x0: Tensor, future: Tensor) -> Tensor:
        """J^C(u; x0, s_F) ``[N]`` under this controller's problem (:meth:`MPCProblem.control_cost`).

        A subclass may override it; :func:`robustgame.costs.control_cost` then uses the override."""
        return self.problem.control_cost(u, x0, future)

    def extra_repr(self) -> str:
        p = self.problem
        return f"n={p.n}, m={p.m}, q={p.q}, horizon={p.horizon}, bounds={p.has_bounds}"
