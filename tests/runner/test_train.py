"""The trainers' optimiser: the foreach Adam they use gives the per-tensor loop's numbers."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict

from robustgame.registry import make
from robustgame.runner.config import TrainConfig
from robustgame.runner.train import MSETrainer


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

    from robustgame.runner.sections import InnerMaxConfig
    from robustgame.runner.train import InnerMaxTrainer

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
    from robustgame.runner.config import load_config

    with pytest.raises(ConfigError, match=r"pgd.lr_schedule: unknown schedule 'cosin'.*'cosine'"):
        load_config(cli.resolve_config("arima_quick"), ["pgd.lr_schedule=cosin"])
