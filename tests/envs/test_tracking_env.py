"""The environment itself: torchrl's spec check, seeding, resets, observations and the ARIMA long series."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.data import Bounded, Unbounded
from torchrl.envs.utils import check_env_specs

import robustgame as rg
from robustgame import errors, keys
from robustgame.envs import SeriesTrackingEnv, TrueFuture, long_series, mpc_policy

H, F, K = 4, 3, 5


def _bank(m: int, p: int = 1, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(m, H + F + K, p, generator=g, dtype=torch.float64).cumsum(1)


def _ctrl(**kw):
    return rg.make("controller", "lq_tracking" if not kw else "mpc_qp", A=[[1.0]], B=[[-1.0]], Q=[[1.0]],
                   R=[[1.0]], horizon=F, **kw)


@pytest.mark.parametrize("bounds, spec", [({}, Unbounded), ({"u_min": -0.5, "u_max": 0.5}, Bounded),
                                          ({"u_max": 0.5}, Unbounded)])
def test_specs_pass_torchrl_check(bounds, spec):
    env = SeriesTrackingEnv(_ctrl(**bounds), _bank(3), torch.ones(1, dtype=torch.float64), H, K)
    assert isinstance(env.action_spec, spec) and env.batch_size == (3,)
    check_env_specs(env, seed=0)
    td = env.rollout(K, mpc_policy(TrueFuture(), _ctrl(**bounds)))
    assert td.batch_size == (3, K)
    obs = td["next"].select(*env.observation_spec.keys())
    assert all(env.observation_spec.is_in(obs[:, k]) for k in range(K))


def test_saturation_applies_the_control_box():
    env = SeriesTrackingEnv(_ctrl(u_min=-0.5, u_max=0.5), _bank(2), torch.ones(1, dtype=torch.float64), H, K)
    td = env.reset()
    td["action"] = torch.tensor([[3.0], [-3.0]], dtype=torch.float64)
    out = env.step(td)["next"]
    torch.testing.assert_close(out[keys.X0], torch.tensor([[0.5], [1.5]], dtype=torch.float64))  # x − clip(u)


def test_observations_slide_along_the_series():
    bank = _bank(2, p=2)
    ctrl = rg.make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=F)
    env = SeriesTrackingEnv(ctrl, bank, torch.zeros(2, 1, dtype=torch.float64), H, K, reference_channels=[1])
    td = env.rollout(K, mpc_policy(TrueFuture(), ctrl))
    for k in range(K):
        assert torch.equal(td[keys.HISTORY][:, k], bank[:, k:k + H])
        assert torch.equal(td[keys.FUTURE][:, k], bank[:, k + H:k + H + F, 1:])
    assert torch.equal(td["next", keys.HISTORY][:, -1], bank[:, K:K + H])
    with pytest.raises(errors.ShapeError, match="reference_channels"):
        SeriesTrackingEnv(ctrl, bank, torch.zeros(2, 1), H, K)  # p = 2 channels, q = 1


def test_seeding_is_reproducible():
    bank = _bank(12)
    env = SeriesTrackingEnv(_ctrl(), bank, torch.ones(1, dtype=torch.float64), H, K, batch_size=4)
    policy = mpc_policy(TrueFuture(), _ctrl())

    def run(seed):
        env.set_seed(seed)
        return env.rollout(K, policy)

    a, b, c = run(3), run(3), run(4)
    assert torch.equal(a["episode"], b["episode"]) and torch.equal(a["next", "reward"], b["next", "reward"])
    assert not torch.equal(a["episode"][:, 0], c["episode"][:, 0])
    assert a["episode"][:, 0].unique().numel() == 4  # drawn without replacement
    # each row replays the bank row it names
    rows = a["episode"][:, 0]
    assert torch.equal(a[keys.HISTORY][:, 0], bank[rows, :H])
    # without a larger bank, episode i is series i at every reset
    fixed = SeriesTrackingEnv(_ctrl(), bank, torch.ones(1, dtype=torch.float64), H, K)
    assert torch.equal(fixed.reset()["episode"], torch.arange(12))


def test_partial_reset_keeps_the_other_rows_and_stepping_past_the_end_is_refused():
    env = SeriesTrackingEnv(_ctrl(), _bank(3), torch.ones(1, dtype=torch.float64), H, K)
    policy = mpc_policy(TrueFuture(), _ctrl())
    td = env.rollout(K, policy)
    last = td[:, -1]["next"].clone()
    with pytest.raises(errors.InvalidInputError, match="reset"):
        env.step(policy(last.clone()))
    last["_reset"] = torch.tensor([[True], [False], [True]])
    out = env.reset(last)
    assert out["step"].flatten().tolist() == [0, K, 0]
    torch.testing.assert_close(out[keys.X0][1], last[keys.X0][1])
    torch.testing.assert_close(out[keys.X0][0], torch.ones(1, dtype=torch.float64))
    # a longer rollout restarts the episodes (torchrl's auto-reset on truncation)
    long = env.rollout(2 * K, policy, break_when_any_done=False)
    torch.testing.assert_close(long["next", "reward"][:, K:], td["next", "reward"])


def test_arima_long_series_continue_the_test_samples():
    ds = rg.make("dataset", "arima", seed=3, n_train=16, n_test=6, n_ood=6, history_len=H, horizon=F,
                 real_series=())
    for split, sigma in (("test", ds.sigma), ("ood", ds.sigma_ood)):
        td = long_series(ds, split, K)
        short = ds.split(split)
        assert td["series"].shape == (6, H + F + K, 1) and td["series"].dtype == short["history"].dtype
        torch.testing.assert_close(td["series"][:, :H + F], torch.cat([short["history"], short["future"]], 1))
        torch.testing.assert_close(td["x0"], short["x0"])
        # the continuation follows the split's own recursion: recover w_t and check its scale
        meta = ds.metadata(split)
        s = td["series"][..., 0].double().numpy()
        w = np.zeros((6, H + F + K - 1))
        for t in range(H + F + K - 1):
            prev = w[:, t - 1] if t else 0.0
            w[:, t] = s[:, t + 1] - meta["mu"] - meta["alpha"] * s[:, t] - meta["beta"] * prev
        tail = w[:, H + F - 1:]
        assert 0.3 * sigma < tail.std() < 3 * sigma
    with pytest.raises(errors.ConfigError, match="real"):
        rg.make("dataset", "arima", n_train=8, n_test=2, n_ood=2).long_split("real", K)
