"""The plugin's scheme: its objective is what it says, and it runs, resumes and sweeps through
robustgame's own commands without robustgame naming it."""

import json

import numpy as np
import pytest
import torch

import robustgame as rg
import robustgame_example  # noqa: F401
from robustgame import keys
from robustgame.errors import ConfigError
from robustgame.testing import check_scheme
from robustgame_example.trades import TradesConfig, TradesTrainer


def test_trades_keeps_the_scheme_contract():
    assert "trades" in rg.available("scheme")
    check_scheme("trades", iterations=3, steps=2, diagnostic_steps=3)


def _one_step(beta: float):
    """One TradesTrainer step on a fixed problem; returns the forecaster's gradient and the two costs."""
    torch.manual_seed(0)
    f = rg.make("forecaster", "mlp", history_len=6, in_channels=1, horizon=4, out_channels=1, hidden_size=8)
    pgd = rg.make("adversary", "pgd", history_len=6, in_channels=1, steps=3, bound=0.3, seed=1)
    ctrl = rg.make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=4)
    attacked = rg.GameCost(f, pgd, ctrl, lambda_f=2.0, lambda_a=2.0)
    clean = rg.GameCost(f, None, ctrl, lambda_f=2.0, lambda_a=2.0)
    g = torch.Generator().manual_seed(2)
    from tensordict import TensorDict

    td = TensorDict({keys.HISTORY: torch.randn(16, 6, 1, generator=g), keys.FUTURE: torch.randn(16, 4, 1, generator=g),
                     keys.X0: torch.randn(16, 1, generator=g)}, batch_size=[16])
    trainer = TradesTrainer(attacked, clean, td, TradesConfig(beta=beta, iterations=1, lr=0.0), seed=0)
    row = trainer.step()
    grad = torch.cat([p.grad.flatten() for p in f.parameters()])
    return grad, row


def test_the_objective_is_clean_plus_beta_times_the_gap():
    _, row = _one_step(0.25)
    assert row["game_cost"] == pytest.approx(row["clean_cost"] + 0.25 * (row["attacked_cost"] - row["clean_cost"]),
                                             rel=1e-6)
    assert row["attacked_cost"] > row["clean_cost"]  # the attack raised 𝒥 on this batch
    # the gradient is linear in β: g(β) = (1 − β) g(0) + β g(1)
    g0, _ = _one_step(0.0)
    g1, _ = _one_step(1.0)
    g_half, _ = _one_step(0.5)
    torch.testing.assert_close(g_half, 0.5 * g0 + 0.5 * g1, rtol=1e-5, atol=1e-7)
    assert not torch.allclose(g0, g1)  # and the attack changes it


def test_a_negative_beta_is_a_named_error(plugin_config):
    with pytest.raises(ConfigError, match="trades.beta must be ≥ 0"):
        plugin_config("trades.beta=-1")
    with pytest.raises(ConfigError, match="unknown key.*'betta'.*did you mean 'beta'"):
        plugin_config("trades.betta=1")


def test_run_interrupted_and_resumed_matches_an_uninterrupted_run(tmp_path, plugin_config):
    from robustgame.cli import main
    from robustgame.runner import RunInterrupted, run_experiment

    whole = run_experiment(plugin_config(), tmp_path / "whole", progress=False)
    with pytest.raises(RunInterrupted):
        run_experiment(plugin_config(), tmp_path / "cut", progress=False, stop_after=("trades", 3))
    # the command line continues it, with a resumable setting of the plugin's own section unchanged
    assert main(["run", "--out", str(tmp_path / "cut"), "--resume", "--no-progress"]) == 0
    resumed = json.loads((tmp_path / "cut" / "results.json").read_text())
    for cond in whole["schemes"]["trades"]:
        np.testing.assert_array_equal(resumed["schemes"]["trades"][cond]["per_sample"],
                                      whole["schemes"]["trades"][cond]["per_sample"])
    assert resumed["diagnostics"]["trades"] == whole["diagnostics"]["trades"]
    gap = whole["diagnostics"]["trades"]
    assert gap["gap"] == pytest.approx(gap["attacked_cost"] - gap["clean_cost"])
    assert gap["gap"] > 0
    assert "sensor_dropout" in whole["schemes"]["trades"] and whole["roles"]["trades"] == "robust"


def test_its_resumable_setting_is_guarded_by_the_driver(tmp_path, plugin_config):
    from robustgame.runner import RunInterrupted, run_experiment

    out = tmp_path / "run"
    with pytest.raises(RunInterrupted):
        run_experiment(plugin_config(), out, progress=False, stop_after=("trades", 5))
    with pytest.raises(ConfigError, match="already ran 5 steps, more than trades.iterations=4"):
        run_experiment(None, out, overrides=["trades.iterations=4"], resume=True, progress=False)
    with pytest.raises(ConfigError, match="cannot change trades.beta"):
        run_experiment(None, out, overrides=["trades.beta=0.9"], resume=True, progress=False)
    res = run_experiment(None, out, overrides=["trades.iterations=6"], resume=True, progress=False)
    assert res["config"]["trades"]["iterations"] == 6


def test_the_plugin_configuration_sweeps(tmp_path, plugin_files):
    """``robustgame sweep`` over two seeds: its Ray workers find the plugin through its entry
    point (the Makefile installs it), as they would any installed plugin."""
    pytest.importorskip("ray")
    from robustgame.cli import main

    config, small = plugin_files
    out = tmp_path / "sweep"
    assert main(["sweep", str(config), "--seeds", "0-1", "--out", str(out), "--num-cpus", "1", *small]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["points"][0]["schemes"]) >= {"trades", "original"}
    assert "sensor_dropout" in summary["points"][0]["schemes"]["trades"]
