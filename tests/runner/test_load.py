"""A finished run, used through the public API: load_run, load_forecaster, export, metrics.csv."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

import robustgame as rg
from robustgame import keys
from robustgame.cli import main
from robustgame.errors import CorruptFileError, UnknownComponentError
from robustgame.runner import run_experiment


@pytest.fixture(scope="module")
def finished(tmp_path_factory, tiny) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("load") / "run"
    cfg = tiny("schemes.run=[original, data_added, random, robust, robust_pgd]", "equilibrium.enabled=false",
               "evaluation.conditions=[original, ood, attack]", "evaluation.extra={}")
    return out, run_experiment(cfg, out, progress=False)


def test_load_run_reproduces_each_schemes_original_test_mean_from_the_loaded_objects(finished):
    out, results = finished
    run = rg.load_run(out)
    test = run.dataset().split("test")
    assert run.config.schemes.run == list(results["schemes"])
    for scheme, conds in results["schemes"].items():
        with torch.no_grad():
            got = run.game_cost(scheme)(test)[keys.LOSS_GAME]
        assert float(got) == pytest.approx(conds["original"]["mean"], rel=1e-6, abs=1e-9), scheme
    # the forecaster is in eval mode and is the scheme's own: schemes forecast differently
    f_orig, f_pgd = run.forecaster("original"), run.forecaster("robust_pgd")
    assert not f_orig.training
    with torch.no_grad():
        a = f_orig(test.clone())[keys.FORECAST]
        b = f_pgd(test.clone())[keys.FORECAST]
    assert not torch.equal(a, b)
    with pytest.raises(UnknownComponentError, match="no forecaster 'oracle'"):
        run.forecaster("oracle")


def test_the_attacked_histories_are_those_the_attack_costs_were_computed_on(finished):
    out, results = finished
    run = rg.load_run(out)
    test = run.dataset().split("test")
    h = run.histories("attack", "robust_pgd")
    assert h.shape == test[keys.HISTORY].shape and not torch.equal(h, test[keys.HISTORY])
    td = test.clone()
    td.set(keys.HISTORY_ADV, h.to(test[keys.HISTORY].dtype))
    game = rg.GameCost(run.forecaster("robust_pgd"), "precomputed", run.controller(), run.config.game.lambda_f,
                       run.config.game.lambda_a, history_scale=run.experiment.stat("history_std"),
                       future_scale=run.experiment.stat("future_std"))
    with torch.no_grad():
        o = game(td)
    cost = (o[keys.REGRET] + o[keys.FORECAST_PENALTY]).double().numpy()
    np.testing.assert_allclose(cost, results["schemes"]["robust_pgd"]["attack"]["per_sample"], rtol=1e-6, atol=1e-9)


def test_an_exported_forecaster_loads_with_weights_only_and_forecasts_identically(finished, tmp_path):
    out, _ = finished
    target = tmp_path / "model.pt"
    assert main(["export", str(out), "--scheme", "robust_pgd", "-o", str(target)]) == 0
    raw = torch.load(target, weights_only=True)  # plain data: nothing executes on load
    assert raw["name"] == "mlp" and raw["scheme"] == "robust_pgd"
    f = rg.load_forecaster(target)
    run = rg.load_run(out)
    history = run.dataset().split("ood")[keys.HISTORY]
    with torch.no_grad():
        assert torch.equal(f(history=history), run.forecaster("robust_pgd")(history=history))
    bad = tmp_path / "bad.pt"
    torch.save({"weights": torch.zeros(3)}, bad)
    with pytest.raises(CorruptFileError, match="not a robustgame forecaster file"):
        rg.load_forecaster(bad)
    assert main(["export", str(out), "--scheme", "nope", "-o", str(tmp_path / "x.pt")]) == 2
    # without --scheme: the run's first robust scheme in schemes.run order (its headline comparison's)
    from robustgame.analysis import load_results

    results = load_results(out)
    headline = next(s for s in results["config"]["schemes"]["run"] if results["roles"][s] == "robust")
    assert main(["export", str(out), "-o", str(tmp_path / "default.pt")]) == 0
    assert (tmp_path / "default.pt").read_bytes() == (out / "models" / f"{headline}.pt").read_bytes()
    assert set(results["improvement_pct"]) and all(
        results["improvement_pct"][b][c] == results["comparisons"][headline][b][c]["improvement_pct"]
        for b in results["improvement_pct"] for c in results["improvement_pct"][b])


def test_metrics_csv_has_one_row_per_training_step(finished):
    out, _ = finished
    run = rg.load_run(out)
    with open(out / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    by_phase: dict[str, list[dict]] = {}
    for r in rows:
        by_phase.setdefault(r["phase"], []).append(r)
    cfg = run.config
    assert len(by_phase["robust"]) == cfg.game.iterations
    assert len(by_phase["robust_pgd"]) == cfg.pgd.iterations
    assert len(by_phase["pretrain"]) == cfg.pretrain.epochs
    assert [int(r["step"]) for r in by_phase["robust"]] == list(range(1, cfg.game.iterations + 1))
    # 𝒥 and both players' gradient norms, as the checkpoint's log has them
    log = run._state["logs"]["robust"]
    np.testing.assert_allclose([float(r["game_cost"]) for r in by_phase["robust"]], log["game_cost"])
    np.testing.assert_allclose([float(r["grad_norm_adversary"]) for r in by_phase["robust"]], log["grad_norm_max"])


def test_the_closed_loop_conditions_are_the_envs_episode_costs_above_a_perfect_forecaster(tmp_path, tiny):
    """closed_loop / closed_loop_ood = robustgame.envs' episode cost of each scheme's forecaster
    on the continued test (OoD) series, minus the perfect forecaster's (recomputed here)."""
    from robustgame.envs import TrueFuture, closed_loop_costs, long_series

    out = tmp_path / "run"
    cfg = tiny("evaluation.conditions=[original, closed_loop, closed_loop_ood]", "evaluation.extra={}",
               "schemes.run=[original, random]", "equilibrium.enabled=false", "evaluation.closed_loop_steps=4")
    results = run_experiment(cfg, out, progress=False)
    run = rg.load_run(out)
    for cond, split in (("closed_loop", "test"), ("closed_loop_ood", "ood")):
        series = long_series(run.dataset(), split, 4)
        assert torch.equal(series["series"][:, :25], run.dataset().split(split)[keys.HISTORY])  # episode i = example i
        floor = closed_loop_costs(TrueFuture(), run.controller(), series, 4)
        for scheme in ("original", "random"):
            want = closed_loop_costs(run.forecaster(scheme), run.controller(), series, 4) - floor
            np.testing.assert_allclose(results["schemes"][scheme][cond]["per_sample"], want.numpy(), rtol=1e-9, atol=1e-12)
        assert results["schemes"]["original"][cond]["per_sample"] != results["schemes"]["random"][cond]["per_sample"]


def test_a_configured_torchrl_logger_gets_every_step_the_hyperparameters_and_the_means(tmp_path, tiny):
    out = tmp_path / "run"
    cfg = tiny("logger={type: csv}", "schemes.run=[original, robust]", "evaluation.conditions=[original]",
               "evaluation.extra={}", "equilibrium.enabled=false")
    results = run_experiment(cfg, out, progress=False)
    scalars = next((out / "logs").rglob("scalars"))

    def read(name: str) -> list[tuple[int, float]]:
        rows = [line.split(",") for line in (scalars / f"{name}.csv").read_text().split()]
        return [(int(r[0]), float(r[1])) for r in rows]

    log = rg.load_run(out)._state["logs"]
    game = read("robust/game_cost")
    np.testing.assert_allclose([v for _, v in game], log["robust"]["game_cost"], rtol=1e-6)
    # each phase on its own step axis, 1, 2, ... as in metrics.csv (not one counter across phases)
    assert [k for k, _ in game] == list(range(1, len(log["robust"]["game_cost"]) + 1))
    pre = read("pretrain/loss")
    assert [k for k, _ in pre] == list(range(1, cfg.pretrain.epochs + 1))
    # the final table's means
    for scheme in ("original", "robust"):
        ((step, mean),) = read(f"results/{scheme}/original")
        assert step == 0 and mean == pytest.approx(results["schemes"][scheme]["original"]["mean"], rel=1e-9)
    # the resolved configuration as hyperparameters, flattened
    (hparams,) = list((out / "logs").rglob("hparams*.txt"))
    text = hparams.read_text()
    assert f"game.lambda_f: {cfg.game.lambda_f}" in text and "dataset.n_train: 48" in text
    assert "schemes.run: ['original', 'robust']" in text


def test_a_growing_perturbation_is_told_from_a_settled_one():
    from robustgame.schemes.game_training import perturbation_keeps_growing

    settled = [-1.0] * 100
    growing = [-1.0] * 80 + [-1.0 - 0.5 * k for k in range(20)]  # the penalty is logged negative
    assert not perturbation_keeps_growing(settled)
    assert perturbation_keeps_growing(growing)
    assert not perturbation_keeps_growing([-1.0] * 5)  # too short to tell
