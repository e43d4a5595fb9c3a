"""The ``robust_union`` scheme (design §7.4): the forecaster against the history box and the
innovations ball together. Its objective is checked against the two attacks run on their own,
as ``robust_pgd`` and ``robust_process`` run them."""

import pytest
import torch

from robustgame import keys, make
from robustgame.adversaries.process import ProcessAttack, ProcessBudget
from robustgame.costs import GameCost
from robustgame.datasets.arima_torch import process_tensors
from robustgame.errors import ConfigError
from robustgame.schemes.process import ALPHA, BETA
from robustgame.schemes.union import UnionInnerMaxConfig, UnionTrainer
from robustgame.scoring import true_plan_costs

H = F = 4


def _case(combine):
    ds = make("dataset", "arima", seed=2, n_train=16, n_test=6, n_ood=6, history_len=H, horizon=F, real_series=(),
              dtype="float64")
    data = ds.split("test")
    p = process_tensors(ds.arma_process("test"))
    ctrl = make("controller", "mpc_native", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=F,
                u_min=[-1.0], u_max=[1.0], x_min=[-2.0], x_max=[12.0]).double()
    torch.manual_seed(0)
    f = make("forecaster", "mlp", history_len=H, in_channels=1, horizon=F, out_channels=1, hidden_size=5).double()
    std = data.get(keys.HISTORY).std(dim=(0, 1))
    pgd = make("adversary", "pgd", history_len=H, in_channels=1, bound=0.5, steps=5, restarts=1, seed=3,
               history_mean=data.get(keys.HISTORY).mean(dim=(0, 1)), history_std=std).double()
    clean = GameCost(f, None, ctrl, 2.0, 2.0, history_scale=[0.5], future_scale=[0.5])
    history = GameCost(f, pgd, ctrl, 2.0, 2.0, history_scale=[0.5], future_scale=[0.5])
    data.set(keys.ADV_MASK, torch.tensor([False, False, True, True, True, False]))
    data.set(ALPHA, p["alpha"])
    data.set(BETA, p["beta"])
    data.set(keys.COST_TRUE_PLAN, true_plan_costs(ctrl, data))
    attack = ProcessAttack(ProcessBudget("l2", 2.0), 6, 1, seed=0)
    trainer = UnionTrainer(clean, history, data, UnionInnerMaxConfig(iterations=2, combine=combine), 0, attack, 0.01,
                           combine)
    return trainer, data, f


def _pieces(trainer, data):
    """Each attacked row's two costs, the attacks run on their own from the trainer's generators
    (the history box as robust_pgd's 𝒥 at δ*, the ball as robust_process's cost at z*), and the
    clean rows' 𝒥."""
    mask = data[keys.ADV_MASK]
    _, _, cost = trainer._attacked(data)
    z, _ = trainer.attack.maximize(cost)
    process = cost.costs(z.detach())
    history = trainer.history_cost(data[mask]).get(keys.GAME_COST)
    clean = trainer.game_cost(data[~mask]).get(keys.GAME_COST)
    return clean, history, process


@pytest.mark.parametrize("combine", ["mean", "max"])
def test_the_objective_combines_the_two_attacks_as_they_run_alone(combine):
    trainer, data, f = _case(combine)
    states = trainer.attack.generator.get_state(), trainer.history_cost.adversary.generator.get_state()
    loss, logged = trainer.objective(data)
    trainer.attack.generator.set_state(states[0])
    trainer.history_cost.adversary.generator.set_state(states[1])
    clean, history, process = _pieces(trainer, data)
    both = torch.stack([history, process])
    attacked = both.mean(0) if combine == "mean" else both.max(0).values
    expected = torch.cat([clean, attacked]).mean()
    torch.testing.assert_close(loss, expected, rtol=1e-12, atol=1e-12)
    params = list(f.parameters())
    for a, b in zip(torch.autograd.grad(loss, params), torch.autograd.grad(expected, params)):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    assert logged["history_cost"] == pytest.approx(float(history.detach().mean()))
    assert logged["process_cost"] == pytest.approx(float(process.detach().mean()))
    # against either threat alone the loss is another number: neither piece is silently dropped
    loss = loss.detach()  # only numbers from here
    alone = [float(torch.cat([clean, x]).mean().detach()) for x in (history, process)]
    if combine == "mean":
        assert all(abs(float(loss) - a) > 1e-6 * abs(a) for a in alone), (float(loss), alone)
    else:
        assert all(float(loss) >= a for a in alone) and float(loss) > min(alone)


def test_the_max_is_above_the_mean_where_the_two_costs_differ():
    (m, dm, _), (x, dx, _) = _case("mean"), _case("max")
    lo, hi = (float(t.objective(d)[0].detach()) for t, d in ((m, dm), (x, dx)))
    assert hi > lo


def test_an_unknown_combine_and_a_bad_section_it_reads_are_named_errors():
    from robustgame import load_config

    with pytest.raises(ConfigError, match=r"robust_union.combine: unknown 'median'; choose one of \['mean', 'max'\]"):
        load_config("arima_closed_loop", ["schemes.run=[original,robust_union]", "robust_union.combine=median"])
    # robust_process is not run, but its section is the ball robust_union trains in
    with pytest.raises(ConfigError, match="radius"):
        load_config("arima_closed_loop", ["schemes.run=[original,robust_union]", "robust_process.radius=-1"])

