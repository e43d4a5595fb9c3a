"""The trainers' optimiser: the foreach Adam they use gives the per-tensor loop's numbers."""

from __future__ import annotations

import copy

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
