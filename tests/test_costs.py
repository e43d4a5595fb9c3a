"""J^C and the game cost 𝒥 against hand computations on small tensors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from robustgame import GameCost, control_cost, keys
from robustgame.controllers.base import ControllerBase
from robustgame.controllers.problem import MPCProblem
from robustgame.errors import ConfigError, InvalidInputError



@pytest.fixture(autouse=True)
def _float64():
    """Hand computations in float64; the default dtype is restored for other test modules."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


def test_control_cost_scalar_by_hand() -> None:
    # x0 = 1, x_{t+1} = x_t − u_t; F = 2, Q = 1, Qf = 3, R = 2
    p = MPCProblem.create(A=1, B=-1, Q=1, R=2, Qf=3, horizon=2)
    u = torch.tensor([[[0.5], [0.2]]])
    s = torch.tensor([[[0.3], [0.1]]])
    # x1 = 0.5, x2 = 0.3 → (0.5−0.3)²·1 + (0.3−0.1)²·3 + (0.5² + 0.2²)·2
    expected = 0.04 + 0.12 + 0.5 + 0.08
    got = control_cost(p, u, torch.ones(1, 1), s)
    assert got.shape == (1,)
    assert got.item() == pytest.approx(expected, abs=1e-12)


def test_control_cost_matches_an_explicit_loop_with_C_E_and_terminal_weight() -> None:
    rng = np.random.default_rng(1)
    n, m, q, F, N = 3, 2, 2, 4, 5
    A = rng.normal(size=(n, n)) * 0.5
    B = rng.normal(size=(n, m))
    C = rng.normal(size=(q, n))
    E = rng.normal(size=(n, q))
    L = rng.normal(size=(q, q)); Q = L @ L.T
    L = rng.normal(size=(q, q)); Qf = L @ L.T + np.eye(q)
    L = rng.normal(size=(m, m)); R = L @ L.T + np.eye(m)
    x0, u, s = rng.normal(size=(N, n)), rng.normal(size=(N, F, m)), rng.normal(size=(N, F, q))

    expected = np.zeros(N)
    for i in range(N):
        x = x0[i]
        for t in range(F):  # u_t applied at t, r_{t+1} = s[:, t] enters the step to x_{t+1}
            expected[i] += u[i, t] @ R @ u[i, t]
            x = A @ x + B @ u[i, t] + E @ s[i, t]
            e = C @ x - s[i, t]
            expected[i] += e @ (Qf if t == F - 1 else Q) @ e

    p = MPCProblem.create(A.tolist(), B.tolist(), Q.tolist(), R.tolist(), F, Qf=Qf.tolist(), C=C.tolist(), E=E.tolist())
    got = control_cost(p, torch.tensor(u), torch.tensor(x0), torch.tensor(s))
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12)
    x = p.rollout(torch.tensor(x0), torch.tensor(u), torch.tensor(s))
    assert x.shape == (N, F + 1, n) and torch.equal(x[:, 0], torch.tensor(x0))


class _ClosedFormLQ(ControllerBase):
    """Test-local unconstrained controller: the condensed QP solved with an explicit inverse."""

    def _solve(self, x0, reference):
        p = self.problem
        N, F, m = x0.shape[0], p.horizon, p.m
        # x = S z + T x0 + W r  (z = stacked u), built column by column from rollouts
        eye = torch.eye(F * m)
        zero_u = torch.zeros(1, F, m)
        S = torch.stack([p.rollout(torch.zeros(1, p.n), eye[j].reshape(1, F, m))[0, 1:].reshape(-1)
                         for j in range(F * m)], dim=1)
        free = p.rollout(x0, zero_u.expand(N, F, m), reference)[:, 1:].reshape(N, -1)  # [N, F n]
        Cb = torch.block_diag(*[p.C] * F)
        Qb = torch.block_diag(*([p.Q] * (F - 1) + [p.Qf]))
        Rb = torch.block_diag(*[p.R] * F)
        H = S.T @ Cb.T @ Qb @ Cb @ S + Rb
        g = (free @ Cb.T - reference.reshape(N, -1)) @ Qb @ Cb @ S
        z = -g @ torch.linalg.inv(H)
        u = z.reshape(N, F, m)
        return p.rollout(x0, u, reference), u


class _Const(TensorDictModuleBase):
    """Forecaster that ignores its input and returns ``value`` (with a gradient path)."""

    def __init__(self, value):
        super().__init__()
        self.value = torch.nn.Parameter(value.clone())
        self.in_keys, self.out_keys = [keys.HISTORY], [keys.FORECAST]
        self.seen = None

    def forward(self, td):
        self.seen = td.get(keys.HISTORY)
        return td.set(keys.FORECAST, self.value.expand_as(self.value))


class _Shift(TensorDictModuleBase):
    """Adversary that adds ``delta`` to the history."""

    def __init__(self, delta):
        super().__init__()
        self.delta = torch.nn.Parameter(torch.as_tensor(delta))
        self.in_keys, self.out_keys = [keys.HISTORY], [keys.HISTORY_ADV]

    def forward(self, td):
        return td.set(keys.HISTORY_ADV, td.get(keys.HISTORY) + self.delta)


def _batch(N=6, H=3, F=4):
    g = torch.Generator().manual_seed(3)
    return TensorDict(
        {keys.HISTORY: torch.randn(N, H, 2, generator=g), keys.FUTURE: torch.randn(N, F, 2, generator=g),
         keys.X0: torch.randn(N, 2, generator=g)},
        batch_size=[N],
    )


def _controller(F=4):
    return _ClosedFormLQ(A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], Q=[[1.0, 0], [0, 0.5]], R=[[0.1]], horizon=F)


PROBLEMS = {
    "arima": dict(A=1, B=-1, Q=1, R=1, horizon=25),  # the paper's (A = I, E = 0, scalars)
    "scalar_with_E_C_Qf": dict(A=0.9, B=0.5, Q=2.3, R=0.37, Qf=5.1, C=1.3, E=0.7, horizon=10),
    "horizon_1": dict(A=1, B=-1, Q=1, R=1, horizon=1),
    "double_integrator": dict(A=[[1, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.1], [0, 0, 0, 1]],
                              B=[[0.005, 0], [0.1, 0], [0, 0.005], [0, 0.1]], Q=np.diag([1, 2, 3, 4]).tolist(),
                              R=[[0.5, 0.1], [0.1, 0.3]], horizon=8),
    "identity_A_one_output": dict(A=[[1, 0], [0, 1]], B=[[1], [0.5]], C=[[1, 0.3]], Q=1.7, R=1.3,
                                  E=[[0], [1]], horizon=10),
    "general": dict(A=[[0.9, 0.2, 0], [-0.1, 0.8, 0.3], [0, 0.1, 1.1]], B=[[1, 0], [0, 1], [0.5, -0.5]],
                    Q=np.eye(3).tolist(), R=np.eye(2).tolist(), E=[[0.3, 0, 0], [0, -0.2, 0], [0.1, 0, 0.4]],
                    horizon=6),
}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_control_cost_matches_the_problems_loop_in_value_and_gradient(name: str, dtype) -> None:
    # control_cost computes J^C in condensed form (matrix products built once per problem);
    # p.cost(p.rollout(...)) is the plain loop over time steps. They differ only by rounding.
    p = MPCProblem.create(**PROBLEMS[name])
    g = torch.Generator().manual_seed(0)
    N = 300
    u = torch.randn(N, p.horizon, p.m, generator=g, dtype=dtype).requires_grad_(True)
    x0 = torch.randn(N, p.n, generator=g, dtype=dtype).requires_grad_(True)
    future = (3 * torch.randn(N, p.horizon, p.q, generator=g, dtype=dtype)).requires_grad_(True)
    w = torch.randn(N, generator=g, dtype=dtype)
    results = []
    for cost in (p.cost(p.rollout(x0, u, future), u, future), control_cost(p, u, x0, future)):
        grads = torch.autograd.grad((w * cost).sum(), [u, x0, future])
        results.append((cost, *grads))
    tol = 2e-6 if dtype == torch.float32 else 1e-13  # relative to the largest entry
    for ref, fast, what in zip(*results, ("J^C", "dJ/du", "dJ/dx0", "dJ/dfuture")):
        assert ref.dtype == fast.dtype == dtype
        err = ((ref - fast).abs().max() / ref.abs().max()).item()
        assert err < tol, f"{what}: relative difference {err:.2e}"


DENSE_C_E_QF = dict(A=[[0.9, 0.2, 0], [-0.1, 0.8, 0.3], [0, 0.1, 1.1]], B=[[1, 0], [0, 1], [0.5, -0.5]],
                    C=[[1, 0.3, 0], [0, -0.5, 1]], E=[[0.3, 0], [0, -0.2], [0.1, 0.4]],
                    Q=[[2, 0.5], [0.5, 1]], Qf=[[5, -1], [-1, 3]], R=[[0.5, 0.1], [0.1, 0.3]], horizon=6)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("fields", [PROBLEMS["scalar_with_E_C_Qf"], DENSE_C_E_QF], ids=["diagonal", "dense"])
def test_costs_control_cost_is_the_problems_own(fields, dtype) -> None:
    # robustgame.costs.control_cost only delegates: bit-identical to MPCProblem.control_cost,
    # given the problem or a controller holding it, in value and gradient
    p = MPCProblem.create(**fields)
    ctrl = _ClosedFormLQ(p)
    g = torch.Generator().manual_seed(2)
    u = torch.randn(40, p.horizon, p.m, generator=g, dtype=dtype).requires_grad_(True)
    x0 = torch.randn(40, p.n, generator=g, dtype=dtype)
    future = torch.randn(40, p.horizon, p.q, generator=g, dtype=dtype)
    own = p.control_cost(u, x0, future)
    (own_grad,) = torch.autograd.grad(own.sum(), u)
    for of in (p, ctrl):
        got = control_cost(of, u, x0, future)
        (got_grad,) = torch.autograd.grad(got.sum(), u)
        assert torch.equal(got, own) and torch.equal(got_grad, own_grad)


class _ScaledCost(_ClosedFormLQ):
    """A controller with a J^C of its own: twice the problem's."""

    def control_cost(self, u, x0, future):
        return 2.0 * self.problem.control_cost(u, x0, future)


def test_a_controller_with_its_own_control_cost_is_scored_by_it() -> None:
    # GameCost's J^C goes through costs.control_cost: a controller's own definition wins over the problem's
    p = MPCProblem.create(**PROBLEMS["double_integrator"])
    g = torch.Generator().manual_seed(3)
    u, x0 = torch.randn(6, p.horizon, p.m, generator=g), torch.randn(6, p.n, generator=g)
    future = torch.randn(6, p.horizon, p.q, generator=g)
    loop = p.cost(p.rollout(x0, u, future), u, future)
    torch.testing.assert_close(control_cost(_ScaledCost(p), u, x0, future), 2.0 * loop, rtol=2e-6, atol=0)
    torch.testing.assert_close(control_cost(_ClosedFormLQ(p), u, x0, future), loop, rtol=2e-6, atol=0)


def test_the_condensed_matrices_follow_an_in_place_edit_of_the_problem() -> None:
    # the matrices are cached on the problem; editing a matrix in place must rebuild them
    p = MPCProblem.create(**PROBLEMS["double_integrator"])
    g = torch.Generator().manual_seed(1)
    u, x0 = torch.randn(5, p.horizon, p.m, generator=g), torch.randn(5, p.n, generator=g)
    future = torch.randn(5, p.horizon, p.q, generator=g)
    before = control_cost(p, u, x0, future)
    p.Q.mul_(2.0)
    p.R[0, 1] = p.R[1, 0] = 0.2
    after = control_cost(p, u, x0, future)
    assert not torch.allclose(before, after)
    torch.testing.assert_close(after, p.cost(p.rollout(x0, u, future), u, future), rtol=2e-6, atol=0)


def test_every_term_of_the_game_cost_by_hand() -> None:
    td = _batch()
    ctrl = _controller()
    forecast = torch.randn(6, 4, 2)
    delta = 0.3
    lf, la = 2.0, 5.0
    loss = GameCost(_Const(forecast), _Shift(delta), ctrl, lambda_f=lf, lambda_a=la)
    out = loss(td.clone())

    _, u_hat = ctrl.solve(td["x0"], forecast)
    _, u_true = ctrl.solve(td["x0"], td["future"])
    j_hat = control_cost(ctrl, u_hat, td["x0"], td["future"])
    j_true = control_cost(ctrl, u_true, td["x0"], td["future"])
    forecast_pen = lf * ((td["future"] - forecast) ** 2).sum(dim=(1, 2))
    perturb_pen = -la * torch.full((6,), delta**2 * 3 * 2)  # H·p entries each shifted by δ

    torch.testing.assert_close(out[keys.COST_FORECAST_PLAN], j_hat)
    torch.testing.assert_close(out[keys.COST_TRUE_PLAN], j_true)
    torch.testing.assert_close(out[keys.REGRET], j_hat - j_true)
    torch.testing.assert_close(out[keys.FORECAST_PENALTY], forecast_pen)
    torch.testing.assert_close(out[keys.PERTURBATION_PENALTY], perturb_pen)
    total = j_hat - j_true + forecast_pen + perturb_pen
    torch.testing.assert_close(out[keys.GAME_COST], total)
    torch.testing.assert_close(out[keys.LOSS_GAME], total.mean())  # batch mean
    # signs: regret and forecast penalty ≥ 0, the perturbation penalty ≤ 0
    assert (out[keys.REGRET] >= -1e-10).all() and (out[keys.FORECAST_PENALTY] > 0).all()
    assert (out[keys.PERTURBATION_PENALTY] < 0).all()
    # the forecaster saw the perturbed history, not the clean one
    torch.testing.assert_close(loss.forecaster.seen, td["history"] + delta)


def test_regret_is_nonnegative_and_zero_on_the_truth() -> None:
    td = _batch(N=50)
    ctrl = _controller()
    noisy = td["future"] + 0.5 * torch.randn(50, 4, 2)
    out = GameCost(_Const(noisy), None, ctrl, 1.0, 1.0)(td.clone())
    assert (out[keys.REGRET] >= -1e-9).all()
    assert out[keys.REGRET].min() > 0  # a wrong forecast always costs something here
    exact = GameCost(_Const(td["future"]), None, ctrl, 1.0, 1.0)(td.clone())
    torch.testing.assert_close(exact[keys.REGRET], torch.zeros(50), atol=1e-9, rtol=0)
    torch.testing.assert_close(exact[keys.PERTURBATION_PENALTY], torch.zeros(50))


def test_channel_scales_divide_the_differences() -> None:
    td = _batch()
    forecast = torch.zeros(6, 4, 2)
    scale_f = torch.tensor([2.0, 0.5])
    out = GameCost(_Const(forecast), _Shift(0.2), _controller(), 1.0, 1.0,
                   history_scale=[0.1, 0.1], future_scale=scale_f)(td.clone())
    torch.testing.assert_close(out[keys.FORECAST_PENALTY], ((td["future"] / scale_f) ** 2).sum(dim=(1, 2)))
    torch.testing.assert_close(out[keys.PERTURBATION_PENALTY], torch.full((6,), -(2.0**2) * 6))


def test_gradients_flow_to_both_players_with_opposite_roles() -> None:
    td = _batch()
    f, a = _Const(torch.zeros(6, 4, 2)), _Shift(0.1)
    out = GameCost(f, a, _controller(), 1.0, 1.0)(td.clone())
    out[keys.LOSS_GAME].backward()
    # d𝒥/dδ = −λa · 2 δ · (H·p) / 1 (mean over N of identical rows): the adversary pays for size
    assert a.delta.grad.item() == pytest.approx(-2 * 0.1 * 6, rel=1e-9)
    assert f.value.grad.abs().sum() > 0


def test_set_keys_renames_and_rejects_unknown_names() -> None:
    td = _batch().rename_key_("history", "obs")
    f = _Const(torch.zeros(6, 4, 2))
    f.in_keys = ["obs"]
    loss = GameCost(f, None, _controller(), 1.0, 1.0)
    loss.set_keys(history="obs", loss="J")
    out = loss(td)
    assert "J" in out.keys() and "obs" in loss.in_keys
    with pytest.raises(ConfigError, match=r"'histroy' \(did you mean 'history'\?\)"):
        loss.set_keys(histroy="x")
    loss.set_keys(history=None)
    assert loss.tensor_keys.history == keys.HISTORY


def test_forecaster_with_the_wrong_shape_is_named() -> None:
    td = _batch()
    with pytest.raises(ValueError, match=r"forecaster must return the future's shape \[6, 4, 2\]"):
        GameCost(_Const(torch.zeros(6, 3, 2)), None, _controller(), 1.0, 1.0)(td)


# -- key routing, the top-level loss, precomputed and per-sample adversaries (issues 12, 15) --
def _models(in_keys=None, H=3, F=4):
    from robustgame import make

    torch.manual_seed(0)
    fore = make("forecaster", "mlp", history_len=H, in_channels=2, horizon=F, out_channels=2, hidden_size=8,
                in_keys=in_keys)
    adv = make("adversary", "mlp", history_len=H, in_channels=2, hidden_size=8, channel_mask=[1], bound=0.5)
    with torch.no_grad():
        for p in list(fore.parameters()) + list(adv.parameters()):
            p.normal_(0, 0.5)
    return fore, adv


def _unchained(forecast, td, ctrl, history_adv, lf, la):
    """𝒥's terms from the definitions, without GameCost."""
    _, u_hat = ctrl.solve(td["x0"], forecast)
    _, u_true = ctrl.solve(td["x0"], td["future"])
    regret = control_cost(ctrl, u_hat, td["x0"], td["future"]) - control_cost(ctrl, u_true, td["x0"], td["future"])
    return (regret + lf * (td["future"] - forecast).pow(2).sum(dim=(1, 2))
            - la * (td["history"] - history_adv).pow(2).sum(dim=(1, 2)))


def test_a_forecaster_reading_history_adv_composes_in_a_sequence_and_in_the_game() -> None:
    from tensordict.nn import TensorDictSequential

    fore, adv = _models(in_keys=[keys.HISTORY_ADV])
    td, ctrl = _batch(), _controller()
    chained = TensorDictSequential(adv, fore)(td.clone())
    game = GameCost(fore, adv, ctrl, 2.0, 3.0)
    out = game(td.clone())
    torch.testing.assert_close(out[keys.FORECAST], chained[keys.FORECAST], rtol=0, atol=0)
    torch.testing.assert_close(out[keys.HISTORY_ADV], chained[keys.HISTORY_ADV], rtol=0, atol=0)
    expected = _unchained(chained[keys.FORECAST], td, ctrl, chained[keys.HISTORY_ADV], 2.0, 3.0)
    torch.testing.assert_close(out[keys.GAME_COST], expected)
    assert (out[keys.HISTORY_ADV] != td["history"]).any()  # the attack did something
    assert set(game.in_keys) == {keys.HISTORY, keys.FUTURE, keys.X0}
    # the same forecaster on clean data: fed the clean history under the key it reads
    clean = GameCost(fore, None, ctrl, 2.0, 3.0)(td.clone())
    torch.testing.assert_close(clean[keys.FORECAST], fore(history_adv=td["history"]), rtol=0, atol=0)
    # and a forecaster reading "history" still sees the perturbed history in the game
    fore_h, _ = _models()
    fore_h.load_state_dict(fore.state_dict())
    torch.testing.assert_close(GameCost(fore_h, adv, ctrl, 2.0, 3.0)(td.clone())[keys.FORECAST],
                               chained[keys.FORECAST], rtol=0, atol=0)


def test_the_torchrl_sum_of_loss_entries_is_the_game_cost_and_its_gradient() -> None:
    fore, adv = _models()
    game = GameCost(fore, adv, _controller(), 1.0, 1.0)
    out = game(_batch())
    # the torchrl habit, with no filter on the key's type: every loss* entry is a top-level scalar
    total = sum(v for k, v in out.items() if k.startswith("loss"))
    assert isinstance(total, torch.Tensor) and total.shape == ()
    assert [k for k in out.keys() if k.startswith("loss")] == [keys.LOSS_GAME] == ["loss_game"]
    assert "loss" not in out.keys()  # no nested ("loss", "game") TensorDict beside it
    torch.testing.assert_close(total, out[keys.GAME_COST].mean(), rtol=0, atol=0)
    # the terms stay under ("game", term), and the sum's gradient is 𝒥's
    terms = out[keys.REGRET] + out[keys.FORECAST_PENALTY] + out[keys.PERTURBATION_PENALTY]
    params = list(fore.parameters())
    g_sum = torch.autograd.grad(total, params, retain_graph=True)
    g_terms = torch.autograd.grad(terms.mean(), params)
    for a, b in zip(g_sum, g_terms):
        torch.testing.assert_close(a, b)
    assert any(a.abs().sum() > 0 for a in g_sum)


def test_game_cost_keys_follow_torchrl_conventions() -> None:
    fore, adv = _models()
    game = GameCost(fore, adv, _controller(), 1.0, 1.0)
    assert game.tensor_keys.loss == keys.LOSS_GAME
    assert keys.LOSS_GAME in game.out_keys
    game.set_keys(loss="loss_j", regret=("game", "r"))
    out = game(_batch())
    assert game.tensor_keys.loss == "loss_j" and "loss_j" in game.out_keys and ("game", "r") in game.out_keys
    assert "loss_j" in out.keys() and ("game", "r") in out.keys(include_nested=True)
    game.set_keys(loss=None)
    assert game.tensor_keys.loss == keys.LOSS_GAME
    with pytest.raises(InvalidInputError, match="sits at the top level"):
        game.set_keys(loss=("loss", "game"))


def test_precomputed_mode_reads_history_adv_and_names_its_absence() -> None:
    fore, adv = _models()
    td, ctrl = _batch(), _controller()
    live = GameCost(fore, adv, ctrl, 1.0, 2.0)(td.clone())
    perturbed = td.clone().set(keys.HISTORY_ADV, live[keys.HISTORY_ADV].detach())
    fixed = GameCost(fore, GameCost.PRECOMPUTED, ctrl, 1.0, 2.0)
    assert keys.HISTORY_ADV in fixed.in_keys
    torch.testing.assert_close(fixed(perturbed)[keys.GAME_COST], live[keys.GAME_COST], rtol=0, atol=0)
    with pytest.raises(KeyError, match="reads the perturbed history from 'history_adv'"):
        fixed(td.clone())
    with pytest.raises(ValueError, match="adversary must be a module, None or 'precomputed'"):
        GameCost(fore, "fixed", ctrl, 1.0, 2.0)


def test_rows_outside_adv_mask_stay_clean_for_every_kind_of_adversary() -> None:
    from robustgame import make

    fore, adv = _models()
    td, ctrl = _batch(), _controller()
    mask = torch.tensor([True, False, True, False, False, True])
    td.set(keys.ADV_MASK, mask)
    pgd = make("adversary", "pgd", history_len=3, in_channels=2, bound=0.5).to(torch.float64)
    for a in (adv, pgd):
        out = GameCost(fore, a, ctrl, 1.0, 2.0)(td.clone())
        h_adv = out[keys.HISTORY_ADV]
        assert torch.equal(h_adv[~mask], td["history"][~mask])
        assert (h_adv[mask] != td["history"][mask]).any()
        assert (out[keys.PERTURBATION_PENALTY][~mask] == 0).all()


def test_a_per_sample_adversary_is_solved_then_held_fixed_danskin() -> None:
    """𝒥 with pgd = 𝒥 at the maximiser of the loss's own per-sample total; the forecaster's
    gradient is that of 𝒥 at δ* fixed; the attack does not lower any sample's cost."""
    from robustgame import make

    fore, _ = _models()
    fore = fore.double()
    td, ctrl = _batch(), _controller()
    pgd_args = dict(history_len=3, in_channels=2, bound=0.5, steps=10, seed=4)
    game = GameCost(fore, make("adversary", "pgd", **pgd_args).double(), ctrl, 1.0, 2.0)
    out = game(td.clone())
    # independently: maximise the per-sample total with a twin attacker (same seed), then fix δ*
    twin = make("adversary", "pgd", **pgd_args).double()
    plain = GameCost(fore, GameCost.PRECOMPUTED, ctrl, 1.0, 2.0)

    def cost_fn(h_adv):
        return plain(td.clone().set(keys.HISTORY_ADV, h_adv))[keys.GAME_COST]

    best = twin.maximize(cost_fn, td)
    torch.testing.assert_close(out[keys.HISTORY_ADV], best, rtol=0, atol=0)
    assert not out[keys.HISTORY_ADV].requires_grad
    at_best = plain(td.clone().set(keys.HISTORY_ADV, best))
    torch.testing.assert_close(out[keys.GAME_COST], at_best[keys.GAME_COST])
    params = list(fore.parameters())
    g_game = torch.autograd.grad(out[keys.LOSS_GAME], params)
    g_fixed = torch.autograd.grad(at_best[keys.LOSS_GAME], params)
    for a, b in zip(g_game, g_fixed):
        torch.testing.assert_close(a, b)
    clean = GameCost(fore, None, ctrl, 1.0, 2.0)(td.clone())
    assert (out[keys.GAME_COST] >= clean[keys.GAME_COST] - 1e-12).all()
    assert (out[keys.GAME_COST] > clean[keys.GAME_COST]).any()
