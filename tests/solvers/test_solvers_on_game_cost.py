"""The solvers and the equilibrium check on the real game cost 𝒥 (GameCost with an MPC inside)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from robustgame import GameCost, check_equilibrium, make

H = F = 5
N = 16


def _setup(hidden: int = 8, dtype: torch.dtype = torch.float32):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    series = 1.0 + torch.cumsum(0.1 * torch.randn(N, H + F, 1, generator=g), dim=1)
    td = TensorDict(history=series[:, :H].to(dtype), future=series[:, H:].to(dtype),
                    x0=torch.ones(N, 1, dtype=dtype), batch_size=[N])
    # the paper's ARIMA system (A = Q = R = 1, B = −1), unconstrained so lq_tracking solves it exactly
    controller = make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=F)
    forecaster = make("forecaster", "mlp", history_len=H, in_channels=1, horizon=F, out_channels=1,
                      hidden_size=hidden).to(dtype)
    adversary = make("adversary", "mlp", history_len=H, in_channels=1, hidden_size=hidden).to(dtype)
    game = GameCost(forecaster, adversary, controller, lambda_f=2.0, lambda_a=2.0)
    return game, td, forecaster, adversary


@pytest.mark.parametrize("name", ["alternating_adam", "simultaneous_gda", "follow_the_ridge"])
def test_each_player_moves_the_game_cost_its_way(name: str) -> None:
    for frozen in ("max", "min"):
        game, td, fore, adv = _setup()
        closure = lambda: game(td)["loss_game"]  # noqa: E731
        J0 = closure().item()
        lrs = {"lr_min": 1e-3, "lr_max": 0.0} if frozen == "max" else {"lr_min": 0.0, "lr_max": 1e-3}
        solver = make("solver", name, min_params=TensorDict.from_module(fore),
                      max_params=TensorDict.from_module(adv), **lrs)
        log = solver.step(closure)
        J1 = closure().item()
        assert log["game_cost"] == pytest.approx(J0)
        if frozen == "max":
            assert J1 < J0, (name, J0, J1)  # the forecaster's step at a fixed adversary lowers 𝒥
        else:
            assert J1 > J0, (name, J0, J1)  # the adversary's step at a fixed forecaster raises it
        assert log["grad_norm_min"] > 0 and log["grad_norm_max"] > 0


def test_alternating_adam_step_lowers_then_raises() -> None:
    game, td, fore, adv = _setup()
    closure = lambda: game(td)["loss_game"]  # noqa: E731
    solver = make("solver", "alternating_adam", min_params=fore, max_params=adv, lr_min=1e-3, lr_max=1e-3)
    log = solver.step(closure)
    assert log["game_cost_after_min"] < log["game_cost"]
    assert closure().item() > log["game_cost_after_min"]
    # the adversary's perturbation has left zero after its first step
    assert (game(td)["history_adv"] - td["history"]).abs().max() > 0


def test_check_on_the_game_cost_matches_the_dense_hessian() -> None:
    """float64, ~100 parameters: Lanczos on products against eigvalsh of the Hessian that
    torch.autograd.functional.hessian builds through the controller."""
    from torch.func import functional_call

    game, td, fore, adv = _setup(hidden=4, dtype=torch.float64)
    for _ in range(20):  # move off the zero-adversary start, so every block is non-trivial
        make("solver", "simultaneous_gda", min_params=fore, max_params=adv, lr_min=0.01,
             lr_max=0.01).step(lambda: game(td)["loss_game"])
    r = check_equilibrium(lambda: game(td)["loss_game"], fore, adv, dense_max_dim=0, lanczos_tol=1e-10)
    assert r.method == "double_backward"

    names = ([f"forecaster.{n}" for n, _ in fore.named_parameters()]
             + [f"adversary.{n}" for n, _ in adv.named_parameters()])
    tensors = list(fore.parameters()) + list(adv.parameters())
    shapes, sizes = [t.shape for t in tensors], [t.numel() for t in tensors]
    theta = torch.cat([t.detach().reshape(-1) for t in tensors])
    buffers = dict(game.named_buffers())

    def flat_cost(th: torch.Tensor) -> torch.Tensor:
        views = [p.view(s) for p, s in zip(torch.split(th, sizes), shapes)]
        return functional_call(game, {**buffers, **dict(zip(names, views))}, (td.clone(recurse=False),))["loss_game"]

    Hs = torch.autograd.functional.hessian(flat_cost, theta)
    nf = sum(p.numel() for p in fore.parameters())
    ef, ea = torch.linalg.eigvalsh(Hs[:nf, :nf]), torch.linalg.eigvalsh(Hs[nf:, nf:])
    scale = max(ef.abs().max().item(), ea.abs().max().item())
    assert r.hess_min_eig == pytest.approx(ef[0].item(), abs=1e-6 * scale + 1e-8)
    assert r.hess_max_eig == pytest.approx(ea[-1].item(), abs=1e-6 * scale + 1e-8)
    assert r.hess_max_spectrum[0] == pytest.approx(ea[0].item(), abs=1e-6 * scale + 1e-8)


def test_check_in_float32_keeps_double_backward_and_agrees_with_float64() -> None:
    """A ReLU forecaster in float32: central differences straddle ReLU kinks and are poor, so
    the probe must not mistake their noise for a missing second derivative; the eigenvalues
    agree with the same game in float64. About 6,600 parameters: this is also the scale test."""
    import copy
    import time

    torch.manual_seed(0)
    n, h = 64, 25
    g = torch.Generator().manual_seed(2)
    series = 1.0 + torch.cumsum(0.1 * torch.randn(n, 2 * h, 1, generator=g), dim=1)
    controller = make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=h)
    fore = make("forecaster", "mlp", history_len=h, in_channels=1, horizon=h, out_channels=1, hidden_size=64)
    adv = make("adversary", "mlp", history_len=h, in_channels=1, hidden_size=64)
    opt = torch.optim.Adam(fore.parameters(), lr=1e-2)
    for _ in range(100):  # pre-train (a trained ReLU net has its kinks close to the data)
        opt.zero_grad()
        torch.nn.functional.mse_loss(fore.predict(series[:, :h]), series[:, h:]).backward()
        opt.step()
    game = GameCost(fore, adv, controller, lambda_f=2.0, lambda_a=2.0)
    td = TensorDict(history=series[:, :h], future=series[:, h:], x0=torch.ones(n, 1), batch_size=[n])
    solver = make("solver", "alternating_adam", min_params=fore, max_params=adv, lr_min=1e-3, lr_max=1e-3)
    for _ in range(100):  # play the game for a while: every Hessian block becomes non-trivial
        solver.step(lambda: game(td)["loss_game"])
    reports = {}
    for dtype in (torch.float32, torch.float64):
        f, a = copy.deepcopy(fore).to(dtype), copy.deepcopy(adv).to(dtype)
        game = GameCost(f, a, controller, lambda_f=2.0, lambda_a=2.0)
        td = TensorDict(history=series[:, :h].to(dtype), future=series[:, h:].to(dtype),
                        x0=torch.ones(n, 1, dtype=dtype), batch_size=[n])
        t0 = time.perf_counter()
        reports[dtype] = check_equilibrium(lambda: game(td)["loss_game"], f, a)
        seconds = time.perf_counter() - t0
    r32, r64 = reports[torch.float32], reports[torch.float64]
    assert r32.num_min_params + r32.num_max_params > 6000
    assert r32.method == "double_backward" and r64.method == "double_backward"
    for key in ("hess_min_spectrum", "hess_max_spectrum"):
        for v32, v64 in zip(getattr(r32, key), getattr(r64, key)):
            assert v32 == pytest.approx(v64, rel=1e-2, abs=1e-2 * max(map(abs, getattr(r64, key))))
    assert seconds < 60.0  # a few seconds on one core; generous for a loaded machine
