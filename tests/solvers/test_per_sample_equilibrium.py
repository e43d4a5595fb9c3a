"""The per-sample local-minimax check on small box-constrained games with known answers.

The game: a forecaster ``forecast = W·history + a·sin(t)`` whose only trainable parameter is t,
the unconstrained ``lq_tracking`` controller, λa = 4 (large enough that each 𝒥_i is a concave
quadratic in its perturbation, small enough that the box binds) and a data set closed under negation (every sample comes with its negative).
Then φ(s) = max_δ 𝒥(s) with s = sin t is even and strictly convex, so

* t = 0 is a local minimax point: dφ/dt = 0 and d²φ/dt² = φ''(0) > 0;
* t = π/2 is stationary (dφ/dt = φ'(1)·cos t = 0) but d²φ/dt² = −φ'(1) < 0: the Schur
  complement, which is exactly d²φ/dt², is negative there.

Each is compared with central differences of φ, computed with an independent strong attack.
"""

from __future__ import annotations

import json
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from robustgame import GameCost, keys, make
from robustgame.errors import InvalidInputError
from robustgame.solvers.equilibrium import check_per_sample_minimax

H, F, BOUND = 3, 2, 0.375
DT = torch.float64


class _Shift(TensorDictModuleBase):
    def __init__(self, t: float) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(5)
        self.register_buffer("W", torch.randn(F, H, generator=g, dtype=DT) * 0.6)
        self.register_buffer("a", torch.tensor([1.0, -0.5], dtype=DT))
        self.t = torch.nn.Parameter(torch.tensor(t, dtype=DT))
        self.in_keys, self.out_keys = [keys.HISTORY], [keys.FORECAST]

    def forward(self, td):
        f = td.get(keys.HISTORY)[..., 0] @ self.W.T + self.a * torch.sin(self.t)
        return td.set(keys.FORECAST, f.unsqueeze(-1))


def _data(n_half: int = 4) -> TensorDict:
    g = torch.Generator().manual_seed(11)
    h = torch.randn(n_half, H, 1, generator=g, dtype=DT)
    s = torch.randn(n_half, F, 1, generator=g, dtype=DT)
    x0 = torch.randn(n_half, 1, generator=g, dtype=DT)
    return TensorDict(history=torch.cat([h, -h]), future=torch.cat([s, -s]), x0=torch.cat([x0, -x0]),
                      batch_size=[2 * n_half])


def _pgd(**kw):
    kw = {"steps": 100, "seed": 0, "bound": BOUND, **kw}  # 𝒥_i concave: one start reaches the maximiser
    return make("adversary", "pgd", history_len=H, in_channels=1, **kw).to(DT)


def _game(t: float, lambda_a: float = 4.0, **pgd):
    ctrl = make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=F)
    return GameCost(_Shift(t), _pgd(**pgd), ctrl, lambda_f=1.0, lambda_a=lambda_a)


def _phi(game: GameCost, td: TensorDict, t: float) -> float:
    """max_δ 𝒥 at t, with an attacker of its own (more steps and restarts, another seed)."""
    with torch.no_grad():
        game.forecaster.t.fill_(t)
    strong = game.with_adversary(_pgd(steps=150, seed=9))
    with torch.no_grad():
        return strong(td)[keys.LOSS_GAME].item()


def _d2phi(game: GameCost, td: TensorDict, t: float, h: float = 1e-3) -> float:
    vals = [_phi(game, td, t + k * h) for k in (-1, 0, 1)]
    with torch.no_grad():
        game.forecaster.t.fill_(t)
    return (vals[0] - 2 * vals[1] + vals[2]) / h**2


def test_certifies_the_symmetric_point_and_its_schur_complement_is_d2phi() -> None:
    td = _data()
    game = _game(0.0)
    rep = check_per_sample_minimax(game, td)
    assert rep.is_local_minimax, rep.failures
    assert rep.verdict.endswith("local minimax") and rep.failures == []
    assert rep.max_first_order and rep.max_second_order and rep.min_first_order
    assert rep.num_active > 0 and rep.num_free > 0  # the box binds somewhere, not everywhere
    assert rep.hess_max_eig < 0 and rep.grad_norm_max < 1e-4 and rep.block_diagonal_error < 1e-10
    assert rep.schur_min_eig == pytest.approx(_d2phi(game, td, 0.0), rel=2e-3)
    assert rep.schur_min_eig > 0
    json.dumps(rep.to_dict())  # results.json can hold it
    assert game.forecaster.t.item() == 0.0  # the parameters are left as they were


def test_names_the_negative_schur_complement_of_a_stationary_point_that_is_not_minimax() -> None:
    td = _data()
    game = _game(math.pi / 2)
    rep = check_per_sample_minimax(game, td)
    assert rep.min_first_order and rep.max_first_order and rep.max_second_order
    assert not rep.is_local_minimax
    assert len(rep.failures) == 1 and "Schur complement" in rep.failures[0]
    assert rep.schur_min_eig == pytest.approx(_d2phi(game, td, math.pi / 2), rel=2e-3)
    assert rep.schur_min_eig < 0
    # the Lanczos path agrees with the dense one
    lan = check_per_sample_minimax(game, td, dense_max_dim=0)
    assert lan.eig_method == "lanczos" and lan.schur_min_eig == pytest.approx(rep.schur_min_eig, rel=1e-8)


def test_names_the_samples_whose_perturbation_is_not_a_best_response() -> None:
    td = _data()
    game = _game(0.0)
    best = game.perturbed_history(td)
    wrong = best.clone()
    wrong[[2, 5]] = td["history"][[2, 5]]  # no perturbation: not stationary in the box
    rep = check_per_sample_minimax(game, td, history_adv=wrong)
    assert not rep.max_first_order and not rep.is_local_minimax
    assert {f["sample"] for f in rep.max_stationarity_failures} == {2, 5}
    assert any("2 of 8 samples" in f for f in rep.failures)
    assert not rep.per_sample["kink"].any() and rep.num_kinks == 0  # smooth there: the attack stopped early
    # at δ = 0 (inside the box) the projected gradient is ∂𝒥_i/∂δ_i itself (σ = 1 here)
    h = wrong.clone().requires_grad_(True)
    grad = torch.autograd.grad(game.terms(td, h)["total"].sum(), h)[0]
    for f in rep.max_stationarity_failures:
        assert f["projected_grad_norm"] == pytest.approx(grad[f["sample"]].norm().item(), rel=1e-10)
    # with adv_mask, only the attacked rows are the max player's, numbered as rows of the input
    td.set(keys.ADV_MASK, torch.tensor([True, False, True, True, False, True, True, True]))
    rep = check_per_sample_minimax(game, td, history_adv=torch.where(td[keys.ADV_MASK].reshape(-1, 1, 1), wrong,
                                                                     td["history"]))
    assert rep.num_attacked == 6 and {f["sample"] for f in rep.max_stationarity_failures} == {2, 5}


def test_names_a_sample_sitting_at_a_minimum_instead_of_a_maximum() -> None:
    """λa = 0: 𝒥_i is convex in δ; at its interior minimiser the gradient vanishes but the
    Hessian on the (all free) coordinates is positive definite, with the eigenvalue we compute."""
    td = _data()
    game = _game(0.0, lambda_a=0.0, bound=50.0)  # a box wide enough to hold the minimiser
    h = td["history"]
    i = 3
    from torch.autograd.functional import hessian, jacobian

    def cost_i(d):
        return game.terms(td[[i]], h[[i]] + d.reshape(1, H, 1))["total"].sum()

    Q = hessian(cost_i, torch.zeros(H, dtype=DT))
    g = jacobian(cost_i, torch.zeros(H, dtype=DT))
    minimiser = -torch.linalg.solve(Q, g)
    assert minimiser.abs().max() < 50.0
    h_adv = game.perturbed_history(td)
    h_adv[i] = h[i] + minimiser.reshape(H, 1)
    rep = check_per_sample_minimax(game, td, history_adv=h_adv)
    assert not rep.max_second_order and not rep.is_local_minimax
    assert [f["sample"] for f in rep.max_curvature_failures] == [i]
    assert rep.max_curvature_failures[0]["hess_max_eig"] == pytest.approx(torch.linalg.eigvalsh(Q)[-1].item(),
                                                                           rel=1e-8)
    assert rep.schur_min_eig is None and any("not formed" in n for n in rep.notes)


def test_blocks_and_schur_match_the_dense_joint_hessian_of_a_linear_forecaster() -> None:
    """Many forecaster parameters: S from the per-sample blocks equals the Schur complement of
    the full joint Hessian (autograd, formed densely) on the free coordinates."""
    torch.manual_seed(0)
    td = _data(3)
    fore = make("forecaster", "mlp", history_len=H, in_channels=1, horizon=F, out_channels=1, num_layers=1).to(DT)
    ctrl = make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=F)
    game = GameCost(fore, _pgd(bound=0.125), ctrl, lambda_f=1.0, lambda_a=8.0)
    h_adv = game.perturbed_history(td)
    rep = check_per_sample_minimax(game, td, history_adv=h_adv)
    lan = check_per_sample_minimax(game, td, history_adv=h_adv, dense_max_dim=0)

    W, c = fore.net.layers[0].weight, fore.net.layers[0].bias
    nW, n = W.numel(), 6
    z0 = (h_adv - td["history"]).reshape(-1)

    def joint(v):
        w, b, z = v[:nW].reshape(W.shape), v[nW:nW + c.numel()], v[nW + c.numel():]
        hist = td["history"] + z.reshape(n, H, 1)
        f = (hist[..., 0] @ w.T + b).unsqueeze(-1)
        _, u_hat = ctrl.solve(td["x0"], f)
        _, u = ctrl.solve(td["x0"], td["future"])
        reg = ctrl.control_cost(u_hat, td["x0"], td["future"]) - ctrl.control_cost(u, td["x0"], td["future"])
        return (reg + (td["future"] - f).pow(2).sum(dim=(1, 2)) - 8.0 * z.reshape(n, -1).pow(2).sum(1)).mean()

    from torch.autograd.functional import hessian

    v0 = torch.cat([W.detach().reshape(-1), c.detach(), z0])
    Hj = hessian(joint, v0)
    nf = nW + c.numel()
    g = torch.autograd.functional.jacobian(joint, v0)[nf:]
    at_bound = z0.abs() >= 0.125 * (1 - 1e-9)
    free = ~(at_bound & (g * z0.sign() > 1e-4 / n))  # the mean's gradient is 𝒥_i's over N
    Hzz = Hj[nf:, nf:][free][:, free]
    S = Hj[:nf, :nf] - Hj[:nf, nf:][:, free] @ torch.linalg.solve(Hzz, Hj[nf:, :nf][free])
    expected = torch.linalg.eigvalsh(S)[0].item()
    assert rep.num_free == int(free.sum()) and 0 < rep.num_free < n * H
    assert rep.schur_min_eig == pytest.approx(expected, rel=1e-8, abs=1e-12)
    assert lan.schur_min_eig == pytest.approx(expected, rel=1e-6, abs=1e-10)
    assert rep.hess_min_spectrum[0] == pytest.approx(torch.linalg.eigvalsh(Hj[:nf, :nf])[0].item(), abs=1e-10)


def test_a_network_adversary_is_named() -> None:
    game = _game(0.0)
    net = make("adversary", "mlp", history_len=H, in_channels=1, bound=BOUND).to(DT)
    with pytest.raises(InvalidInputError, match="needs a per-sample adversary"):
        check_per_sample_minimax(game.with_adversary(net), _data())


def test_a_float32_game_is_checked_on_a_float64_copy() -> None:
    import copy

    td = _data()
    game = _game(0.0)
    h_adv = game.perturbed_history(td)
    ref = check_per_sample_minimax(game, td, history_adv=h_adv)
    game32 = copy.deepcopy(game).to(torch.float32)
    td32 = td.apply(lambda t: t.float())
    rep = check_per_sample_minimax(game32, td32, history_adv=h_adv.float(), dtype=torch.float64)
    assert rep.is_local_minimax and rep.method == "double_backward"
    assert rep.schur_min_eig == pytest.approx(ref.schur_min_eig, rel=1e-5)
    assert game32.forecaster.t.dtype == torch.float32  # the given game is untouched


class _Kinked(_Shift):
    """``_Shift`` plus 3·|history_0|: 𝒥_i has a kink where the first history value crosses 0."""

    def forward(self, td):
        td = super().forward(td)
        x0 = td.get(keys.HISTORY)[:, 0, 0]
        return td.set(keys.FORECAST, td.get(keys.FORECAST) + 3.0 * x0.abs().reshape(-1, 1, 1))


def test_tells_a_kink_from_an_attack_that_stopped_early() -> None:
    """δ_0 = −h_0 puts every sample on the kink of |·|, the other coordinates at their best
    response given that (plain projected ascent here). There autograd's gradient is not a
    derivative: a sample is named a kink exactly where 𝒥_i falls along it, and the others,
    which can still rise, are named as attacks that stopped early."""
    td = _data()
    td["history"][:, 0, 0] = 0.2 * torch.sign(td["history"][:, 0, 0])  # inside the box: |−h_0| < 0.375
    ctrl = make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=F)
    game = GameCost(_Kinked(0.0), _pgd(), ctrl, lambda_f=1.0, lambda_a=4.0)
    h = td["history"]
    d = torch.zeros_like(h)
    free = torch.ones_like(h, dtype=torch.bool)
    free[:, 0, 0] = False
    for _ in range(1000):
        x = (h + d).requires_grad_(True)
        g = torch.autograd.grad(game.terms(td, x)["total"].sum(), x)[0]
        d = torch.where(free, (d + 0.02 * g).clamp(-BOUND, BOUND), d)
    h_adv = h + d
    h_adv[:, 0, 0] = 0.0  # exactly on the kink
    x = h_adv.clone().requires_grad_(True)
    g0 = torch.autograd.grad(game.terms(td, x)["total"].sum(), x)[0][:, 0, 0]
    step = torch.zeros_like(h)
    step[:, 0, 0] = 1e-6 * g0.sign()
    with torch.no_grad():
        falls = game.terms(td, h_adv + step)["total"] < game.terms(td, h_adv)["total"]
    rep = check_per_sample_minimax(game, td, history_adv=h_adv)
    assert not rep.per_sample["stationary"].any()
    assert rep.per_sample["kink"].tolist() == falls.tolist()
    assert 0 < rep.num_kinks < 8
    assert any("kink" in f for f in rep.failures) and any("attack with more steps" in f for f in rep.failures)
