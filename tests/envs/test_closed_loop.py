"""Closed-loop costs against hand-written receding-horizon loops (issue 17's "done when").

The reference loops below share nothing with robustgame.envs: NumPy dynamics and costs, and a
*different* controller for the plans (``lq_tracking`` unbounded, ``mpc_qp`` bounded), each
asked for one plan per step, of which the first control is applied.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

import robustgame as rg
from robustgame import errors, keys
from robustgame.envs import SeriesTrackingEnv, TrueFuture, closed_loop_costs, long_series, mpc_policy

H, F, K, N = 6, 5, 7, 4

# a 2-state plant tracking 1 channel (C picks the first state) with the series also pushing it (E ≠ 0),
# so every index of the dynamics and of the cost is exercised
PLANT = dict(A=[[1.0, 0.1], [0.0, 0.9]], B=[[0.0], [0.5]], Q=[[2.0]], R=[[0.3]], Qf=[[5.0]], C=[[1.0, 0.0]],
             E=[[0.05], [0.0]])
BOUNDS = dict(u_min=[-0.4], u_max=[0.4])


def _series(n: int = N, steps: int = K, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    T = H + F + steps
    t = torch.arange(T, dtype=torch.float64)
    s = torch.sin(0.4 * t + torch.rand(n, 1, generator=g, dtype=torch.float64) * 6) \
        + 0.1 * torch.randn(n, T, generator=g, dtype=torch.float64)
    x0 = torch.randn(n, 2, generator=g, dtype=torch.float64) * 0.5
    return s[..., None], x0


def reference_loop(plan, series, x0, steps, forecast=None, plant=PLANT) -> np.ndarray:
    """Σ_k stage cost of the receding-horizon loop, by hand. ``plan(x, ref) -> u [N, F, m]``;
    ``forecast(k, x_k) -> [N, F, 1]`` the reference planned on at step k (default: the truth)."""
    A, B, C, E, Q, R, Qf = (np.asarray(plant[k], dtype=np.float64) for k in ("A", "B", "C", "E", "Q", "R", "Qf"))
    s = series.numpy()
    x = x0.numpy().copy()
    cost = np.zeros(len(x))
    for k in range(steps):
        ref = s[:, H + k:H + k + F] if forecast is None else forecast(k, x)
        u0 = plan(torch.as_tensor(x), torch.as_tensor(ref))[:, 0].numpy()
        r = s[:, H + k]
        x = x @ A.T + u0 @ B.T + r @ E.T
        e = x @ C.T - r
        W = Qf if k == steps - 1 else Q
        cost += np.einsum("ni,ij,nj->n", e, W, e) + np.einsum("ni,ij,nj->n", u0, R, u0)
    return cost


def _solver(name: str, **kw):
    ctrl = rg.make("controller", name, horizon=F, **PLANT, **kw)
    return lambda x, ref: ctrl.solve(x, ref)[1].detach()


@pytest.mark.parametrize("name", ["lq_tracking", "mpc_qp", "mpc_native"])
def test_perfect_forecaster_without_bounds_is_receding_horizon_lq(name):
    series, x0 = _series()
    ctrl = rg.make("controller", name, horizon=F, **PLANT)
    got = closed_loop_costs(TrueFuture(), ctrl, series, K, x0=x0, history_len=H)
    want = reference_loop(_solver("lq_tracking"), series, x0, K)
    assert got.dtype == torch.float64 and got.shape == (N,)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", ["mpc_native", "mpc_qp"])
def test_perfect_forecaster_with_bounds_is_receding_horizon_qp(name):
    series, x0 = _series()
    ctrl = rg.make("controller", name, horizon=F, **PLANT, **BOUNDS)
    got = closed_loop_costs(TrueFuture(), ctrl, series, K, x0=x0, history_len=H)
    want = reference_loop(_solver("mpc_qp", **BOUNDS), series, x0, K)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-6, atol=1e-6)
    # the bounds bind, so the unconstrained loop is a different (cheaper) loop
    free = reference_loop(_solver("lq_tracking"), series, x0, K)
    assert np.abs(free - want).max() > 1e-3


class LastValue(torch.nn.Module):
    """Persistence: every forecast step is the last observed value."""

    def forward(self, history):
        return history[:, -1:].expand(-1, F, -1).clone()


def test_adversary_perturbs_the_history_at_every_step():
    series, x0 = _series()
    ctrl = rg.make("controller", "lq_tracking", horizon=F, **PLANT)
    forecaster = TensorDictModule(LastValue(), in_keys=[keys.HISTORY], out_keys=[keys.FORECAST])
    shift = TensorDictModule(lambda h: h + 0.3 * torch.arange(H, dtype=h.dtype)[:, None],
                             in_keys=[keys.HISTORY], out_keys=[keys.HISTORY_ADV])
    got = closed_loop_costs(forecaster, ctrl, series, K, shift, x0=x0, history_len=H)
    s = series.numpy()
    attacked = reference_loop(_solver("lq_tracking"), series, x0, K,
                              forecast=lambda k, x: np.repeat(s[:, H + k - 1:H + k] + 0.3 * (H - 1), F, axis=1))
    np.testing.assert_allclose(got.numpy(), attacked, rtol=1e-9, atol=1e-9)
    clean = closed_loop_costs(forecaster, ctrl, series, K, x0=x0, history_len=H)
    assert np.abs(clean.numpy() - attacked).min() > 1e-3  # the attack changed every episode


def test_float32_networks_in_the_float64_loop():
    """The runner's float32 forecaster and adversary, cast at the policy's edges."""
    series, x0 = _series()
    ctrl = rg.make("controller", "mpc_qp", horizon=F, **PLANT, **BOUNDS)
    f = rg.make("forecaster", "mlp", history_len=H, in_channels=1, horizon=F, out_channels=1)
    a = rg.make("adversary", "mlp", history_len=H, in_channels=1, bound=0.5)
    with torch.no_grad():
        for prm in a.parameters():
            prm.normal_(0, 0.3)  # its last layer starts at zero: make it perturb
    got = closed_loop_costs(f, ctrl, series, K, a, x0=x0, history_len=H)
    s = series
    hand = lambda k, x: f.predict(a.attack(s[:, k:k + H].float())).detach().double().numpy()  # noqa: E731
    want = reference_loop(_solver("mpc_qp", **BOUNDS), series, x0, K, forecast=hand)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-5, atol=1e-5)
    assert np.abs(got.numpy() - closed_loop_costs(f, ctrl, series, K, x0=x0, history_len=H).numpy()).max() > 1e-4


def test_a_fixed_plan_scores_its_control_cost():
    """With K = F, replaying one open-loop plan step by step costs exactly J^C of that plan."""
    series, x0 = _series(steps=F)
    ctrl = rg.make("controller", "lq_tracking", horizon=F, **PLANT)
    U = torch.randn(N, F, 1, dtype=torch.float64)
    env = SeriesTrackingEnv(ctrl, series, x0, H, F)
    replay = TensorDictModule(lambda step: U[torch.arange(N), step[:, 0]], in_keys=["step"], out_keys=["action"])
    td = env.rollout(F, replay)
    got = -td["next", "reward"].sum(dim=(1, 2))
    future = series[:, H:H + F]
    torch.testing.assert_close(got, ctrl.control_cost(U, x0, future), rtol=1e-12, atol=1e-12)
    assert td["next", "truncated"][:, -1].all() and not td["next", "done"][:, :-1].any()


def test_batches_and_long_series_tensordict():
    ds = rg.make("dataset", "arima", seed=0, n_train=16, n_test=5, n_ood=5, history_len=H, horizon=F,
                 real_series=())
    series = long_series(ds, "test", K)
    ctrl = rg.make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=F)
    whole = closed_loop_costs(TrueFuture(), ctrl, series, K, history_len=H)
    chunked = closed_loop_costs(TrueFuture(), ctrl, series, K, history_len=H, batch_size=2)
    torch.testing.assert_close(whole, chunked, rtol=0, atol=0)
    one = closed_loop_costs(TrueFuture(), ctrl, series[3:4], K, history_len=H)
    torch.testing.assert_close(whole[3:4], one, rtol=1e-12, atol=1e-12)


def test_policy_writes_the_plan_and_its_first_control():
    series, x0 = _series()
    ctrl = rg.make("controller", "mpc_qp", horizon=F, **PLANT, **BOUNDS)
    env = SeriesTrackingEnv(ctrl, series, x0, H, K)
    td = env.reset()
    mpc_policy(TrueFuture(), ctrl)(td)
    x, u = ctrl.solve(x0, series[:, H:H + F])
    torch.testing.assert_close(td[keys.PLAN_U], u)
    torch.testing.assert_close(td["action"], u[:, 0])
    assert torch.equal(td[keys.FORECAST], series[:, H:H + F])


def test_bad_inputs_are_named():
    series, x0 = _series()
    ctrl = rg.make("controller", "lq_tracking", horizon=F, **PLANT)
    with pytest.raises(errors.ShapeError, match="H \\+ F \\+ K"):
        closed_loop_costs(TrueFuture(), ctrl, series, K + 1, x0=x0, history_len=H)
    with pytest.raises(errors.InvalidInputError, match="x0"):
        closed_loop_costs(TrueFuture(), ctrl, series, K, history_len=H)
    # without a forecaster's history_len, H = T − F − K
    torch.testing.assert_close(closed_loop_costs(TrueFuture(), ctrl, series, K, x0=x0),
                               closed_loop_costs(TrueFuture(), ctrl, series, K, x0=x0, history_len=H))
    with pytest.raises(errors.ShapeError, match="H \\+ F \\+ K"):
        closed_loop_costs(TrueFuture(), ctrl, series, K, x0=x0, history_len=H + 1)
    with pytest.raises(errors.ConfigError, match="long_split"):
        long_series(object(), "test", K)
    with pytest.raises(errors.InvalidInputError, match="TensorDict module"):
        mpc_policy(LastValue(), ctrl)
    bad = TensorDict({"x0": x0}, batch_size=[N])
    with pytest.raises(errors.InvalidInputError, match="'series'"):
        closed_loop_costs(TrueFuture(), ctrl, bad, K, history_len=H)


def test_a_per_sample_attack_maximises_each_steps_game_cost():
    """``pgd`` inside a GameCost: at step k it perturbs window k (inside its box) to maximise that
    window's 𝒥; the hand loop calls the same GameCost on each window it builds itself."""
    series, x0 = _series()
    ctrl = rg.make("controller", "mpc_qp", horizon=F, **PLANT, **BOUNDS)
    f = rg.make("forecaster", "mlp", history_len=H, in_channels=1, horizon=F, out_channels=1)
    pgd = rg.make("adversary", "pgd", history_len=H, in_channels=1, bound=0.5, steps=4, random_start=False)
    game = rg.GameCost(f, pgd, ctrl, lambda_f=2.0, lambda_a=2.0)
    with pytest.raises(errors.InvalidInputError, match="GameCost"):
        mpc_policy(f, ctrl, pgd)
    got = closed_loop_costs(f, ctrl, series, K, game, x0=x0, history_len=H)
    seen = []

    def attacked_forecast(k, x):
        window = TensorDict({keys.HISTORY: series[:, k:k + H].float(), keys.FUTURE: series[:, H + k:H + k + F].float(),
                             keys.X0: torch.as_tensor(x).float()}, batch_size=[N])
        adv = game(window)[keys.HISTORY_ADV].detach()
        seen.append((adv - window[keys.HISTORY]).abs().max().item())
        return f.predict(adv).detach().double().numpy()

    want = reference_loop(_solver("mpc_qp", **BOUNDS), series, x0, K, forecast=attacked_forecast)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-5, atol=1e-5)
    assert 0 < max(seen) <= 0.5 + 1e-6  # it moved the history, within the box (σ_H = 1 here)
    clean = closed_loop_costs(f, ctrl, series, K, x0=x0, history_len=H)
    assert got.mean() > clean.mean()
