"""The trainers' optimiser: the foreach Adam they use gives the per-tensor loop's numbers."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict

from robustgame.registry import make
from robustgame.configuration.loader import TrainConfig
from robustgame.schemes.trainers import MSETrainer


def test_mse_trainer_matches_a_per_tensor_adam_loop_bit_for_bit() -> None:
    """Three epochs of the trainer against the same minibatches stepped by hand with
    ``torch.optim.Adam(foreach=False)``: the parameters must be equal exactly."""
    g = torch.Generator().manual_seed(0)
    td = TensorDict({"history": torch.randn(96, 6, 2, generator=g), "future": torch.randn(96, 4, 1, generator=g)},
                    batch_size=[96])
    std = torch.tensor([0.7])
    f = make("forecaster", "mlp", history_len=6, in_channels=2, horizon=4, out_channels=1, hidden_size=16)
    ref = copy.deepcopy(f)
    cfg = TrainConfig(epochs=3, lr=1e-2, batch_size=32, weight_decay=1e-3)
    trainer = MSETrainer(f, td, cfg, std, seed=5)
    for _ in range(3):
        trainer.step()

    opt = torch.optim.Adam(ref.parameters(), lr=1e-2, weight_decay=1e-3, foreach=False)
    shuffle = torch.Generator().manual_seed(5)
    ref.train()
    for _ in range(3):
        order = torch.randperm(96, generator=shuffle)
        for start in range(0, 96, 32):
            batch = td[order[start:start + 32]]
            err = (ref(history=batch["history"]) - batch["future"]) / std
            opt.zero_grad(set_to_none=True)
            err.pow(2).mean().backward()
            opt.step()
    for p, q in zip(f.parameters(), ref.parameters()):
        assert torch.equal(p, q)


class _QuadraticGameCost(torch.nn.Module):
    """A stand-in for 𝒥 at the inner maximiser: ½‖W x − y‖² on the batch, no adversary."""

    def __init__(self) -> None:
        super().__init__()
        self.forecaster = torch.nn.Linear(3, 1, bias=False)
        self.adversary = None

    def forward(self, batch: TensorDict) -> TensorDict:
        from robustgame import keys

        r = self.forecaster(batch["x"]) - batch["y"]
        loss = 0.5 * r.pow(2).mean()
        zero = torch.zeros(batch.batch_size)
        return TensorDict({keys.LOSS_GAME: loss, keys.REGRET: r.detach().squeeze(-1), keys.PERTURBATION_PENALTY: zero},
                          batch_size=[])


def test_inner_max_trainer_cosine_schedule_is_the_closed_form_at_every_step() -> None:
    """``pgd.lr_schedule: cosine``: step t uses lr·½(1 + cos(π t / T)). Against Adam stepped by
    hand with that closed form set before each step, the parameters agree exactly; the constant
    schedule's last steps would not (its lr stays 1e-2 where the cosine's is near 0)."""
    import math

    from robustgame.schemes.options import InnerMaxConfig
    from robustgame.schemes.trainers import InnerMaxTrainer

    g = torch.Generator().manual_seed(1)
    td = TensorDict({"x": torch.randn(40, 3, generator=g), "y": torch.randn(40, 1, generator=g)}, batch_size=[40])
    T = 8
    results = {}
    for schedule in ("cosine", "constant"):
        cost = _QuadraticGameCost()
        torch.nn.init.constant_(cost.forecaster.weight, 0.5)
        trainer = InnerMaxTrainer(cost, td, InnerMaxConfig(iterations=T, lr=1e-2, lr_schedule=schedule), seed=0)
        lrs = []
        while not trainer.done:
            lrs.append(trainer.step()["lr"])
        results[schedule] = (cost.forecaster.weight.detach().clone(), lrs)

    ref = torch.nn.Linear(3, 1, bias=False)
    torch.nn.init.constant_(ref.weight, 0.5)
    opt = torch.optim.Adam(ref.parameters(), lr=1e-2, foreach=False)
    for t in range(T):
        for group in opt.param_groups:
            group["lr"] = 1e-2 * 0.5 * (1 + math.cos(math.pi * t / T))
        opt.zero_grad()
        (0.5 * (ref(td["x"]) - td["y"]).pow(2).mean()).backward()
        opt.step()
    w_cos, lrs_cos = results["cosine"]
    assert lrs_cos[0] == 1e-2 and lrs_cos[T // 2] == pytest.approx(5e-3) and lrs_cos[-1] < 1e-3
    assert torch.equal(w_cos, ref.weight.detach())
    assert results["constant"][1] == [1e-2] * T
    assert not torch.allclose(results["constant"][0], w_cos)


def test_unknown_lr_schedule_is_a_named_error() -> None:
    from robustgame.errors import ConfigError
    from robustgame import cli
    from robustgame.configuration.loader import load_config

    with pytest.raises(ConfigError, match=r"pgd.lr_schedule: unknown schedule 'cosin'.*'cosine'"):
        load_config(cli.resolve_config("arima_quick"), ["pgd.lr_schedule=cosin"])


def test_inner_max_trainer_ema_keeps_the_closed_form_average_and_resumes_exactly() -> None:
    """``pgd.ema_decay: d``: what the scheme keeps is θ̄_1 = θ_1, θ̄_t = d·θ̄_{t-1} + (1 − d)·θ_t over
    the iterates θ_t, computed here by hand from a run without averaging (averaging does not feed
    back, so the iterates are the same). Model selection keeps the average too, and a trainer
    restored from a mid-run checkpoint ends with the same average bit for bit."""
    from robustgame.schemes.options import InnerMaxConfig
    from robustgame.schemes.selection import Selection
    from robustgame.schemes.trainers import InnerMaxTrainer

    g = torch.Generator().manual_seed(2)
    td = TensorDict({"x": torch.randn(40, 3, generator=g), "y": torch.randn(40, 1, generator=g)}, batch_size=[40])
    T, d = 10, 0.8

    def trainer(ema):
        cost = _QuadraticGameCost()
        torch.nn.init.constant_(cost.forecaster.weight, 0.5)
        return InnerMaxTrainer(cost, td, InnerMaxConfig(iterations=T, lr=5e-2, batch_size=10, ema_decay=ema), seed=3)

    plain = trainer(None)
    iterates = []
    while not plain.done:
        plain.step()
        iterates.append(plain.game_cost.forecaster.weight.detach().clone())
    average = iterates[0]
    for w in iterates[1:]:
        average = d * average + (1 - d) * w

    ema = trainer(d)
    kept = ema.kept()["forecaster"]
    scores = []
    ema.selection = Selection(lambda: scores.append(kept.weight.detach().clone()) or -len(scores),
                              ema.snapshot, every=5)
    while not ema.done:
        ema.step()
    assert torch.equal(ema.game_cost.forecaster.weight, iterates[-1])  # the iterates themselves
    assert torch.allclose(kept.weight, average, atol=1e-7)
    assert not torch.allclose(average, iterates[-1], atol=1e-4)
    assert torch.equal(ema.selection.best_state["forecaster"]["weight"], scores[-1])  # selection kept θ̄
    ema.finalize()
    assert torch.allclose(ema.game_cost.forecaster.weight, average, atol=1e-7)

    first = trainer(d)
    for _ in range(4):
        first.step()
    resumed = trainer(d)
    resumed.load_state_dict(first.state_dict())
    while not resumed.done:
        resumed.step()
    assert torch.equal(resumed.kept()["forecaster"].weight, kept.weight)

    # without selection, finalize loads the average
    no_sel = trainer(d)
    while not no_sel.done:
        no_sel.step()
    no_sel.finalize()
    assert torch.equal(no_sel.game_cost.forecaster.weight, kept.weight)


@pytest.mark.parametrize("decay", [0.0, 1.0, 1.5])
def test_ema_decay_outside_the_open_unit_interval_is_a_named_error(decay) -> None:
    from robustgame.errors import ConfigError
    from robustgame import cli
    from robustgame.configuration.loader import load_config

    with pytest.raises(ConfigError, match=r"pgd.ema_decay must be in \(0, 1\)"):
        load_config(cli.resolve_config("arima_quick"), [f"pgd.ema_decay={decay}"])
