"""Contract check of game solvers: one step of min over ``min_params``, max over ``max_params``."""

from __future__ import annotations

import io
from typing import Any, Callable

import torch

from robustgame.testing._common import Check, guarded, generator

__all__ = ["check_solver"]


def _game():
    """A strongly convex–concave game with a non-quadratic coupling, at a non-stationary start."""
    g = generator(0)
    B = torch.randn(3, 2, generator=g, dtype=torch.float64)
    x = torch.nn.Parameter(torch.randn(3, generator=g, dtype=torch.float64))
    w = torch.nn.Parameter(torch.randn(2, 2, generator=g, dtype=torch.float64))
    y = torch.nn.Parameter(torch.randn(2, generator=g, dtype=torch.float64))

    def closure() -> torch.Tensor:
        return (x**2).sum() + (w**2).sum() + torch.tanh(x) @ B @ (y + w.sum(0)) - (y**2).sum()

    return closure, [x, w], [y]


@guarded
def check_solver(solver: str | Callable[..., Any], *, lr: float = 1e-2, **kwargs: Any) -> None:
    """Check a game solver on a small convex–concave game.

    ``step`` logs floats (``game_cost`` = 𝒥 before the step, both gradient norms); with the
    other player frozen (its learning rate 0) a small step lowers 𝒥 for the minimiser and raises
    it for the maximiser; a checkpoint (parameters and ``state_dict`` through ``torch.save`` /
    ``torch.load(weights_only=True)``) continues exactly; a foreign state is rejected.

    Args:
        solver: a registered name or a class taking ``min_params, max_params, lr_min, lr_max``.
        lr: the learning rate of both players.
        **kwargs: further construction arguments.

    Raises:
        AssertionError: naming the solver and what failed.
    """
    c = Check("solver", solver, dict(kwargs))

    def build(mins, maxs, lr_min=lr, lr_max=lr):
        return c.build(min_params=mins, max_params=maxs, lr_min=lr_min, lr_max=lr_max)

    c.section("step log")
    closure, mins, maxs = _game()
    J0 = closure().item()
    log = build(mins, maxs).step(closure)
    c.require({"game_cost", "grad_norm_min", "grad_norm_max"} <= set(log),
              f"step must log game_cost, grad_norm_min, grad_norm_max; got {sorted(log)}")
    c.require(all(isinstance(v, float) for v in log.values()),
              f"logged values must be Python floats, got {({k: type(v).__name__ for k, v in log.items()})}")
    c.require(abs(log["game_cost"] - J0) <= 1e-9 * (1 + abs(J0)), f"game_cost {log['game_cost']} is not 𝒥 = {J0} "
              f"before the step")

    c.section("each player improves")
    for lr_min, lr_max, better in ((lr / 10, 0.0, "lower"), (0.0, lr / 10, "raise")):
        closure, mins, maxs = _game()
        build(mins, maxs, lr_min, lr_max).step(closure)
        J = closure().item()
        c.require(J < J0 if better == "lower" else J > J0,
                  f"with lr_min={lr_min}, lr_max={lr_max} a step must {better} 𝒥 (from {J0} to {J})")

    c.section("checkpoint")
    closure, mins, maxs = _game()
    s = build(mins, maxs)
    for _ in range(3):
        s.step(closure)
    buf = io.BytesIO()
    torch.save({"params": [p.detach().clone() for p in mins + maxs], "solver": s.state_dict()}, buf)
    for _ in range(3):
        s.step(closure)
    uninterrupted = [p.detach().clone() for p in mins + maxs]
    buf.seek(0)
    try:
        ckpt = torch.load(buf, weights_only=True)
    except Exception as exc:
        c.fail(f"state_dict must load with torch.load(weights_only=True): {exc}")
    closure2, mins2, maxs2 = _game()
    with torch.no_grad():
        for p, v in zip(mins2 + maxs2, ckpt["params"]):
            p.copy_(v)
    restored = build(mins2, maxs2)
    restored.load_state_dict(ckpt["solver"])
    for _ in range(3):
        restored.step(closure2)
    c.require(all(torch.equal(p.detach(), q) for p, q in zip(mins2 + maxs2, uninterrupted)),
              "a solver restored from its state_dict must continue exactly as the uninterrupted one")
    if any(v.abs().sum() > 0 for k, v in ckpt["solver"].items() if "exp_avg" in k or "buffer" in k):
        closure3, mins3, maxs3 = _game()  # the state matters: a solver not restored ends elsewhere
        with torch.no_grad():
            for p, v in zip(mins3 + maxs3, ckpt["params"]):
                p.copy_(v)
        cold = build(mins3, maxs3)
        for _ in range(3):
            cold.step(closure3)
        c.require(not all(torch.equal(p.detach(), q) for p, q in zip(mins3 + maxs3, uninterrupted)),
                  "the state_dict holds moments, yet a solver started without it ends at the same point")

    c.section("foreign state")
    state = build(*_game()[1:]).state_dict()
    with c.raises((ValueError, KeyError), "a state_dict with an unknown entry"):
        build(*_game()[1:]).load_state_dict({**state, "bogus.entry": torch.zeros(1)})
    _, mins_small, maxs_small = _game()
    other = build(mins_small[:1], maxs_small)
    if set(other.state_dict()) != set(state):
        with c.raises((ValueError, KeyError), "the state_dict of a solver over other parameters"):
            other.load_state_dict(state)
