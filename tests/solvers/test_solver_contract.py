"""Contract of every registered solver (built-in or plugin), made with the common arguments only."""

from __future__ import annotations

import io

import pytest
import torch

from robustgame import available, make
from robustgame.errors import InvalidInputError

NAMES = available("solver")


def _game():
    """A strongly convex–concave game with a non-quadratic coupling, at a non-stationary start."""
    g = torch.Generator().manual_seed(0)
    B = torch.randn(3, 2, generator=g, dtype=torch.float64)
    x = torch.nn.Parameter(torch.randn(3, generator=g, dtype=torch.float64))
    w = torch.nn.Parameter(torch.randn(2, 2, generator=g, dtype=torch.float64))
    y = torch.nn.Parameter(torch.randn(2, generator=g, dtype=torch.float64))

    def closure() -> torch.Tensor:
        return (x**2).sum() + (w**2).sum() + torch.tanh(x) @ B @ (y + w.sum(0)) - (y**2).sum()

    return closure, [x, w], [y]


@pytest.mark.parametrize("name", NAMES)
def test_step_logs_floats(name: str) -> None:
    closure, mins, maxs = _game()
    solver = make("solver", name, min_params=mins, max_params=maxs, lr_min=1e-2, lr_max=1e-2)
    J0 = closure().item()
    log = solver.step(closure)
    assert {"game_cost", "grad_norm_min", "grad_norm_max"} <= set(log)
    assert all(isinstance(v, float) for v in log.values())
    assert log["game_cost"] == pytest.approx(J0)


@pytest.mark.parametrize("name", NAMES)
def test_each_player_improves_its_own_objective(name: str) -> None:
    """With the other player frozen (its lr 0), a small step lowers 𝒥 (minimiser) or raises it."""
    closure, mins, maxs = _game()
    J0 = closure().item()
    make("solver", name, min_params=mins, max_params=maxs, lr_min=1e-3, lr_max=0.0).step(closure)
    assert closure().item() < J0
    closure, mins, maxs = _game()
    make("solver", name, min_params=mins, max_params=maxs, lr_min=0.0, lr_max=1e-3).step(closure)
    assert closure().item() > J0


@pytest.mark.parametrize("name", NAMES)
def test_restored_state_continues_exactly(name: str) -> None:
    """3 steps, checkpoint (parameters + state_dict through torch.save/torch.load(weights_only)),
    3 more steps; a fresh solver restored from the checkpoint ends at the same point."""
    closure, mins, maxs = _game()
    solver = make("solver", name, min_params=mins, max_params=maxs, lr_min=2e-2, lr_max=2e-2)
    for _ in range(3):
        solver.step(closure)
    buf = io.BytesIO()
    torch.save({"params": [p.detach().clone() for p in mins + maxs], "solver": solver.state_dict()}, buf)
    for _ in range(3):
        solver.step(closure)
    uninterrupted = [p.detach().clone() for p in mins + maxs]

    buf.seek(0)
    ckpt = torch.load(buf, weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in ckpt["solver"].values())
    closure2, mins2, maxs2 = _game()
    with torch.no_grad():
        for p, v in zip(mins2 + maxs2, ckpt["params"]):
            p.copy_(v)
    restored = make("solver", name, min_params=mins2, max_params=maxs2, lr_min=2e-2, lr_max=2e-2)
    restored.load_state_dict(ckpt["solver"])
    for _ in range(3):
        restored.step(closure2)
    assert all(torch.equal(p.detach(), q) for p, q in zip(mins2 + maxs2, uninterrupted))

    # and where the state holds moments, a fresh solver that is *not* restored ends elsewhere
    if any(v.abs().sum() > 0 for k, v in ckpt["solver"].items() if "exp_avg" in k or "buffer" in k):
        closure3, mins3, maxs3 = _game()
        with torch.no_grad():
            for p, v in zip(mins3 + maxs3, ckpt["params"]):
                p.copy_(v)
        cold = make("solver", name, min_params=mins3, max_params=maxs3, lr_min=2e-2, lr_max=2e-2)
        for _ in range(3):
            cold.step(closure3)
        assert not all(torch.equal(p.detach(), q) for p, q in zip(mins3 + maxs3, uninterrupted))


@pytest.mark.parametrize("name", NAMES)
def test_load_state_dict_rejects_a_foreign_state(name: str) -> None:
    closure, mins, maxs = _game()
    solver = make("solver", name, min_params=mins, max_params=maxs, lr_min=1e-2, lr_max=1e-2)
    state = solver.state_dict()
    with pytest.raises((InvalidInputError, ValueError, KeyError)):
        solver.load_state_dict({**state, "bogus.entry": torch.zeros(1)})
    _, mins_small, maxs_small = _game()
    other = make("solver", name, min_params=mins_small[:1], max_params=maxs_small, lr_min=1e-2, lr_max=1e-2)
    if set(other.state_dict()) != set(state):
        with pytest.raises((InvalidInputError, ValueError, KeyError)):
            other.load_state_dict(state)
