"""The closed-loop environment refuses bad actions, bad seeds and a step before reset (issue 32).

A NaN action used to give NaN rewards without a word, and a wrong shape, a step before
reset or a seed such as -1 or "abc" a traceback from deep inside torch or numpy. Each is now
a named error that says what was wrong and what is expected, and the env still passes
torchrl's own spec check.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

import robustgame as rg
from robustgame.envs import SeriesTrackingEnv, TrueFuture, closed_loop_costs, mpc_policy
from robustgame.errors import InvalidInputError, ShapeError

H, F, K, M = 4, 3, 5, 3


def _ctrl():
    return rg.make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=F)


def _bank(T: int = H + F + K) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    return torch.randn(M, T, 1, generator=g, dtype=torch.float64).cumsum(1)


def _env(**kw) -> SeriesTrackingEnv:
    return SeriesTrackingEnv(_ctrl(), _bank(), torch.ones(1, dtype=torch.float64), H, K, **kw)


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_a_non_finite_action_is_refused_instead_of_nan_rewards(value):
    env = _env()
    td = env.reset()
    td["action"] = torch.tensor([[0.1], [value], [0.2]], dtype=torch.float64)
    with pytest.raises(InvalidInputError) as e:
        env.step(td)
    msg = str(e.value)
    assert "action contains NaN or inf in episode row(s) [1]" in msg and "finite controls" in msg
    td["action"] = torch.zeros(M, 1, dtype=torch.float64)  # the same tensordict with a finite action steps
    assert torch.isfinite(env.step(td)["next", "reward"]).all()


@pytest.mark.parametrize("shape", [(M, 2), (M,), (M, 1, 1)])
def test_an_action_of_the_wrong_shape_is_refused_naming_the_expected_one(shape):
    env = _env()
    td = env.reset()
    td.set("action", torch.zeros(shape, dtype=torch.float64))
    with pytest.raises(ShapeError) as e:
        env.step(td)
    assert f"[N, m] = [{M}, 1]" in str(e.value) and f"got {list(shape)}" in str(e.value)


def test_a_missing_action_is_refused():
    env = _env()
    with pytest.raises(InvalidInputError, match=r"step\(\) needs an 'action' \[N, m\] = \[3, 1\]"):
        env.step(env.reset())


def test_step_before_reset_is_refused():
    env = _env()
    td = TensorDict({"action": torch.zeros(M, 1, dtype=torch.float64)}, batch_size=[M])
    with pytest.raises(InvalidInputError, match=r"step\(\) before reset\(\).*call td = env.reset\(\) first"):
        env.step(td)
    # a state-less tensordict after a reset is refused too, naming the entries it lacks
    env.reset()
    with pytest.raises(InvalidInputError, match=r"without \['x0', 'step', 'episode'\]"):
        env.step(td)


@pytest.mark.parametrize("seed", [-1, "abc", 1.5, True, 2**64])
def test_a_bad_seed_is_refused(seed):
    env = _env(batch_size=2)
    with pytest.raises(InvalidInputError) as e:
        env.set_seed(seed)
    assert f"got {seed!r}" in str(e.value) and "integer in [0, 2**64)" in str(e.value)
    with pytest.raises(InvalidInputError, match="seed must be None or an integer"):
        _env(batch_size=2, seed=seed)


def test_good_seeds_and_the_spec_check_still_pass():
    env = _env(batch_size=2)
    for seed in (0, 2**64 - 1, None):
        env.set_seed(seed)
    check_env_specs(env, seed=0)
    td = env.rollout(K, mpc_policy(TrueFuture(), _ctrl()))
    assert torch.isfinite(td["next", "reward"]).all()


@pytest.mark.parametrize("steps", [0, -2, True, 2.0])
def test_closed_loop_costs_refuses_steps_that_are_not_positive_integers(steps):
    with pytest.raises(InvalidInputError) as e:
        closed_loop_costs(TrueFuture(), _ctrl(), _bank(), steps, x0=torch.ones(M, 1, dtype=torch.float64))
    msg = str(e.value)
    assert "steps (closed-loop steps per episode, K) must be a positive integer" in msg and "pass steps >= 1" in msg


def test_closed_loop_costs_refuses_more_steps_than_the_series_hold():
    bank = _bank()  # T = H + F + K = 12
    x0 = torch.ones(M, 1, dtype=torch.float64)
    with pytest.raises(ShapeError) as e:  # H read off the series: nothing is left for a history
        closed_loop_costs(TrueFuture(), _ctrl(), bank, 100, x0=x0)
    msg = str(e.value)
    assert "series has T = 12 steps, too few for K = 100 closed-loop steps" in msg and "pass steps <= 8" in msg
    with pytest.raises(ShapeError, match=r"need T >= H \+ F \+ K = 107"):  # H given
        closed_loop_costs(TrueFuture(), _ctrl(), bank, 100, x0=x0, history_len=H)
    assert closed_loop_costs(TrueFuture(), _ctrl(), bank, K, x0=x0).shape == (M,)  # the most that fit
