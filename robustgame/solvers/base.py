"""The base of every game solver: parameter sets as TensorDicts, gradients, state, checkpoints.

A game solver seeks a local equilibrium of ``min over min_params, max over max_params`` of a
scalar 𝒥. It is used like a torch optimizer, but its closure only *evaluates* 𝒥 (no
``backward`` inside): the solver takes the derivatives it needs with ``torch.autograd.grad``
and never touches ``.grad``::

    solver = make("solver", "alternating_adam", min_params=TensorDict.from_module(forecaster),
                  max_params=TensorDict.from_module(adversary), lr_min=1e-3, lr_max=1e-3)
    for batch in loader:
        log = solver.step(lambda: game(batch)["loss_game"])

Parameters may be given as a list of tensors, a TensorDict of them (for example
``TensorDict.from_module(module)``; entries that do not require grad, such as buffers, are
skipped) or a module. Inside, each set is a TensorDict that shares storage with the given
tensors, and update rules are TensorDict arithmetic over a whole set at once. The solver's own
state (moments, step counts, warm starts) is one nested TensorDict, :attr:`GameSolverBase.state`;
:meth:`state_dict` flattens it to a ``{name: tensor}`` dict that ``torch.load(weights_only=True)``
reads back.
"""

from __future__ import annotations

import math
from typing import Callable, Iterable, Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor, nn

from robustgame.errors import InvalidInputError, ShapeError, SolverFailedError

__all__ = [
    "GameSolverBase",
    "Closure",
    "as_param_set",
    "td_dot",
    "td_norm",
    "td_zeros_like",
    "td_from_leaves",
    "td_leaves",
    "Direction",
    "check_max_steps",
]

Closure = Callable[[], Tensor]
ParamsLike = TensorDictBase | nn.Module | Iterable[Tensor]


# -- TensorDict helpers -------------------------------------------------------------------
def td_leaves(td: TensorDictBase) -> list[Tensor]:
    """The leaf tensors of ``td`` in a fixed order (its nested keys' order)."""
    return [td.get(k) for k in td.keys(include_nested=True, leaves_only=True)]


def td_from_leaves(template: TensorDictBase, tensors: Sequence[Tensor]) -> TensorDict:
    """A new TensorDict with ``template``'s nested keys holding ``tensors`` (same order as :func:`td_leaves`)."""
    out = TensorDict({}, batch_size=[])
    for key, t in zip(template.keys(include_nested=True, leaves_only=True), tensors, strict=True):
        out.set(key, t)
    return out


def td_zeros_like(td: TensorDictBase) -> TensorDict:
    """Detached zeros with ``td``'s structure, shapes, dtypes and devices."""
    return td_from_leaves(td, [torch.zeros_like(t, memory_format=torch.contiguous_format).detach()
                               for t in td_leaves(td)])


def td_dot(a: TensorDictBase, b: TensorDictBase) -> Tensor:
    """Σ over all leaves of ⟨a, b⟩ (a 0-dim tensor; 0 for two empty sets, as for a player
    without parameters)."""
    total = None
    for x, y in zip(td_leaves(a), td_leaves(b), strict=True):
        term = (x * y).sum()
        total = term if total is None else total + term
    if total is None:
        if td_leaves(b):
            raise InvalidInputError("td_dot of an empty and a non-empty TensorDict")
        return torch.zeros((), dtype=torch.float64)
    return total


def td_norm(a: TensorDictBase) -> Tensor:
    """The Euclidean norm of all leaves of ``a`` taken together (a 0-dim tensor)."""
    return td_dot(a, a).sqrt()


def as_param_set(params: ParamsLike, name: str, allow_empty: bool = False) -> TensorDict:
    """Turn a list of tensors, a TensorDict or a module into a TensorDict of trainable leaves.

    The result shares storage with the given tensors (in-place updates move the model).

    Raises:
        InvalidInputError: nothing trainable (unless ``allow_empty``), a tensor that is not a
            floating-point leaf requiring grad, or a tensor given twice.
    """
    if isinstance(params, nn.Module):
        params = TensorDict.from_module(params)
    if isinstance(params, TensorDictBase):
        out = TensorDict({}, batch_size=[])
        for key in params.keys(include_nested=True, leaves_only=True):
            t = params.get(key)
            if isinstance(t, Tensor) and t.requires_grad:  # buffers (normalisation stats, ...) stay put
                out.set(key, t)
    elif isinstance(params, Tensor):
        raise InvalidInputError(f"{name} must be a list of tensors or a TensorDict, not a single tensor; "
                                f"wrap it in a list: {name}=[tensor]")
    else:
        try:
            tensors = list(params)
        except TypeError as exc:
            raise InvalidInputError(f"{name} must be a list of tensors, a TensorDict or a module, "
                                    f"got {type(params).__name__}") from exc
        out = TensorDict({}, batch_size=[])
        for i, t in enumerate(tensors):
            if not isinstance(t, Tensor):
                raise InvalidInputError(f"{name}[{i}] is a {type(t).__name__}, expected a tensor")
            out.set(str(i), t)
    leaves = td_leaves(out)
    if not leaves and not allow_empty:
        raise InvalidInputError(f"{name} holds no tensor that requires grad; pass the parameters to optimise")
    for key, t in zip(out.keys(include_nested=True, leaves_only=True), leaves):
        if not t.is_floating_point():
            raise InvalidInputError(f"{name}[{key!r}] has dtype {t.dtype}; parameters must be floating point")
        if not (t.requires_grad and t.is_leaf):
            raise InvalidInputError(f"{name}[{key!r}] must be a leaf tensor with requires_grad=True "
                                    f"(an nn.Parameter), so that it can be updated in place")
    if len({id(t) for t in leaves}) != len(leaves):
        raise InvalidInputError(f"{name} lists the same tensor twice")
    return out


# -- update directions ---------------------------------------------------------------------
class Direction:
    """Turns a gradient ``g`` of the loss a player *descends* into the step to add to it.

    ``kind``: ``"sgd"`` (``−lr·g``), ``"momentum"`` (heavy ball, ``b ← μ b + g``, ``−lr·b``) or
    ``"adam"`` (Kingma & Ba, bias-corrected: ``−lr · m̂ / (√v̂ + eps)``). Its state is a
    TensorDict created by :meth:`init`; :meth:`__call__` updates it in place.
    """

    KINDS = ("sgd", "momentum", "adam")

    def __init__(self, kind: str, lr: float, *, momentum: float = 0.9, betas: Sequence[float] = (0.9, 0.999),
                 eps: float = 1e-8) -> None:
        if kind not in self.KINDS:
            raise InvalidInputError(f"optimizer must be one of {self.KINDS}, got {kind!r}")
        _check_nonneg("lr", lr)
        if not 0.0 <= momentum < 1.0:
            raise InvalidInputError(f"momentum must be in [0, 1), got {momentum}")
        betas = tuple(float(b) for b in betas)
        if len(betas) != 2 or not all(0.0 <= b < 1.0 for b in betas):
            raise InvalidInputError(f"betas must be two numbers in [0, 1), got {betas}")
        if eps <= 0:
            raise InvalidInputError(f"eps must be > 0, got {eps}")
        self.kind, self.lr, self.momentum, self.betas, self.eps = kind, float(lr), float(momentum), betas, float(eps)

    def init(self, params: TensorDictBase) -> TensorDict:
        state = TensorDict({"step": torch.zeros((), dtype=torch.float64)}, batch_size=[])
        if self.kind == "momentum":
            state.set("buffer", td_zeros_like(params))
        elif self.kind == "adam":
            state.set("exp_avg", td_zeros_like(params))
            state.set("exp_avg_sq", td_zeros_like(params))
        return state

    def __call__(self, grad: TensorDictBase, state: TensorDict) -> TensorDict:
        state.get("step").add_(1)
        if self.kind == "sgd":
            return grad * (-self.lr)
        if self.kind == "momentum":
            buf = state.get("buffer")
            buf.mul_(self.momentum).add_(grad)
            return buf * (-self.lr)
        b1, b2 = self.betas
        t = state.get("step").item()
        m, v = state.get("exp_avg"), state.get("exp_avg_sq")
        m.mul_(b1).add_(grad * (1.0 - b1))
        v.mul_(b2).add_(grad * grad * (1.0 - b2))
        step_size = self.lr / (1.0 - b1**t)
        denom = (v / (1.0 - b2**t)).sqrt().add_(self.eps)
        return (m / denom) * (-step_size)


def check_max_steps(max_steps: int) -> int:
    """``max_steps`` (maximiser steps per minimiser step) or a named error."""
    if not isinstance(max_steps, int) or isinstance(max_steps, bool) or max_steps < 1:
        raise InvalidInputError(f"max_steps must be a positive integer, got {max_steps!r}")
    return max_steps


def _check_nonneg(name: str, value: float) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
        raise InvalidInputError(f"{name} must be a finite number ≥ 0, got {value!r}")


# -- the solver base -------------------------------------------------------------------------
class GameSolverBase:
    """Shared machinery of the game solvers (see the module docstring for the protocol).

    Args:
        min_params: the parameters that minimise 𝒥 (list of tensors, TensorDict or module).
        max_params: the parameters that maximise 𝒥. May be empty: with a per-sample adversary
            (``"pgd"``, which holds no parameters and answers inside the closure) the solver
            then steps the minimiser only, and logs ``grad_norm_max`` as 0.
        lr_min, lr_max: the two players' step sizes (≥ 0; 0 freezes a player).
        max_grad_norm: if given, each player's gradient is rescaled to at most this norm
            before its update (a guard against the occasional huge gradient through the MPC).

    Subclassing: build the per-player :class:`Direction` objects, put every piece of state in
    ``self.state`` (a TensorDict; create all entries in ``__init__`` so checkpoints have a
    fixed layout), and implement :meth:`step`. Use :meth:`_evaluate` and :meth:`_grads` to
    call the closure and differentiate, and :meth:`_apply` to move a player.
    """

    def __init__(self, min_params: ParamsLike, max_params: ParamsLike, lr_min: float, lr_max: float, *,
                 max_grad_norm: float | None = None) -> None:
        _check_nonneg("lr_min", lr_min)
        _check_nonneg("lr_max", lr_max)
        if max_grad_norm is not None and not (max_grad_norm > 0):
            raise InvalidInputError(f"max_grad_norm must be > 0 or None, got {max_grad_norm!r}")
        self.min_params = as_param_set(min_params, "min_params")
        self.max_params = as_param_set(max_params, "max_params", allow_empty=True)
        shared = {id(t) for t in td_leaves(self.min_params)} & {id(t) for t in td_leaves(self.max_params)}
        if shared:
            raise InvalidInputError(f"{len(shared)} tensor(s) appear in both min_params and max_params; "
                                    f"each parameter belongs to one player")
        self.lr_min, self.lr_max = float(lr_min), float(lr_max)
        self.max_grad_norm = max_grad_norm
        self.state = TensorDict({"step": torch.zeros((), dtype=torch.float64)}, batch_size=[])

    # -- the protocol ---------------------------------------------------------------------
    def step(self, closure: Closure) -> dict[str, float]:
        """Take one step of the game; returns the floats to log for it."""
        raise NotImplementedError

    def state_dict(self) -> dict[str, Tensor]:
        """A snapshot of the solver's state as ``{dotted name: tensor}`` (tensors only)."""
        return {k: v.detach().clone() for k, v in self.state.flatten_keys(".").to_dict().items()}

    def load_state_dict(self, state_dict: Mapping[str, Tensor]) -> None:
        """Restore a snapshot from :meth:`state_dict` (of a solver made with the same parameters).

        Raises:
            InvalidInputError: missing or unexpected entries (for example a solver of another kind).
            ShapeError: an entry's shape differs (the parameters changed).
        """
        flat = self.state.flatten_keys(".")
        expected, given = set(flat.keys()), set(state_dict.keys())
        if expected != given:
            missing, unexpected = sorted(expected - given), sorted(given - expected)
            raise InvalidInputError(
                f"{type(self).__name__}.load_state_dict: missing entries {missing[:8]}, unexpected entries "
                f"{unexpected[:8]}; was the state saved by another solver or for other parameters?")
        for key in sorted(expected):
            value = state_dict[key]
            if not isinstance(value, Tensor):
                raise InvalidInputError(f"state entry {key!r} is a {type(value).__name__}, expected a tensor")
            target = flat.get(key)
            if value.shape != target.shape:
                raise ShapeError(f"state entry {key!r} has shape {list(value.shape)}, expected "
                                 f"{list(target.shape)} (did the parameters change?)")
        for key in expected:  # all checked first, so a failed load changes nothing
            self.state.get(tuple(key.split("."))).copy_(state_dict[key])

    @property
    def has_max_player(self) -> bool:
        """False when ``max_params`` is empty (see the class doc)."""
        return bool(td_leaves(self.max_params))

    @property
    def num_steps(self) -> int:
        return int(self.state.get("step").item())

    # -- helpers for subclasses -------------------------------------------------------------
    def _evaluate(self, closure: Closure) -> Tensor:
        loss = closure()
        if not isinstance(loss, Tensor) or loss.numel() != 1:
            raise InvalidInputError(f"the closure must return the scalar game cost as a tensor, got "
                                    f"{type(loss).__name__}{'' if not isinstance(loss, Tensor) else list(loss.shape)}")
        loss = loss.reshape(())
        if not torch.isfinite(loss):
            raise SolverFailedError(f"{type(self).__name__}: the closure returned {loss.item()} at step "
                                    f"{self.num_steps}; lower the learning rates, set max_grad_norm, or check "
                                    f"the inputs")
        if not loss.requires_grad:
            raise InvalidInputError("the closure's value does not depend on any parameter (requires_grad=False); "
                                    "is it evaluated under torch.no_grad()?")
        return loss

    def _grads(self, loss: Tensor, sets: Sequence[TensorDictBase], create_graph: bool = False,
               retain_graph: bool | None = None) -> list[TensorDict]:
        """∇ of ``loss`` with respect to each parameter set (zeros where it does not depend on it)."""
        leaves = [td_leaves(s) for s in sets]
        flat = [t for group in leaves for t in group]
        grads = () if not flat else torch.autograd.grad(loss, flat, allow_unused=True, create_graph=create_graph,
                                                        retain_graph=retain_graph, materialize_grads=True)
        out, i = [], 0
        for s, group in zip(sets, leaves):
            g = grads[i:i + len(group)]
            i += len(group)
            bad = [k for k, t in zip(s.keys(include_nested=True, leaves_only=True), g) if not torch.isfinite(t).all()]
            if bad:
                raise SolverFailedError(f"{type(self).__name__}: non-finite gradient for {bad[:5]} at step "
                                        f"{self.num_steps}; lower the learning rates or set max_grad_norm")
            out.append(td_from_leaves(s, list(g)))
        return out

    def _clip(self, grad: TensorDict) -> tuple[TensorDict, float]:
        norm = td_norm(grad).item()
        if self.max_grad_norm is not None and norm > self.max_grad_norm:
            grad = grad * (self.max_grad_norm / norm)
        return grad, norm

    @staticmethod
    def _apply(params: TensorDictBase, update: TensorDictBase) -> None:
        with torch.no_grad():
            params.add_(update.detach())

    def _extra_max_steps(self, closure: Closure, count: int, direction: Direction, state: TensorDict) -> None:
        """``count`` more ascent steps of the maximiser alone, 𝒥 evaluated again before each."""
        if not self.has_max_player:
            return
        for _ in range(count):
            (g_max,) = self._grads(self._evaluate(closure), [self.max_params])
            g_max, _ = self._clip(g_max)
            self._apply(self.max_params, direction(-g_max, state))  # ascent

    def _count_step(self) -> None:
        self.state.get("step").add_(1)

    def __repr__(self) -> str:
        n_min = sum(t.numel() for t in td_leaves(self.min_params))
        n_max = sum(t.numel() for t in td_leaves(self.max_params))
        return (f"{type(self).__name__}(lr_min={self.lr_min}, lr_max={self.lr_max}, min params={n_min}, "
                f"max params={n_max}, steps={self.num_steps})")

