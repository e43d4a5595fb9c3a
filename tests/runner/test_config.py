"""Configuration loading: schema, overrides, suggestions for typos, the shipped files."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from robustgame.errors import ConfigError, UnknownComponentError
from robustgame.configuration.loader import ExperimentConfig, apply_overrides, config_from_dict, load_config, parse_overrides

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _base() -> dict:
    return yaml.safe_load((CONFIGS / "arima_quick.yaml").read_text())


@pytest.mark.parametrize("name", ["arima.yaml", "arima_quick.yaml", "lane_change.yaml"])
def test_shipped_configs_validate_against_the_registry(name):
    cfg = load_config(CONFIGS / name)
    assert isinstance(cfg, ExperimentConfig)
    assert cfg.controller.name in ("mpc_native", "mpc_qp", "mpc_cvxpylayers", "lq_tracking")
    # round trip: plain data -> config -> plain data
    assert config_from_dict(cfg.to_dict()).to_dict() == cfg.to_dict()


def test_paper_sizes():
    a = load_config(CONFIGS / "arima.yaml")
    assert (a.dataset.args["n_train"], a.dataset.args["n_test"], a.game.lambda_f, a.game.lambda_a) == (4000, 1000, 2.0, 2.0)
    assert a.game.iterations == 500 and a.controller.args["A"] == [[1.0]] and a.controller.args["B"] == [[-1.0]]
    lc = load_config(CONFIGS / "lane_change.yaml")
    assert (lc.dataset.args["n_train"], lc.dataset.args["n_test"], lc.game.lambda_f, lc.game.lambda_a) == (500, 100, 10.0, 10.0)
    assert lc.game.iterations == 2000


def test_lane_change_matrices_are_the_double_integrator():
    import torch

    from robustgame.controllers.dynamics import double_integrator

    lc = load_config(CONFIGS / "lane_change.yaml")
    A, B = double_integrator(0.1, 2)
    assert torch.allclose(torch.tensor(lc.controller.args["A"], dtype=torch.float64), A)
    assert torch.allclose(torch.tensor(lc.controller.args["B"], dtype=torch.float64), B)
    assert lc.controller.args["Q"] == torch.eye(4).tolist() and lc.controller.args["R"] == torch.eye(2).tolist()


def test_wrong_top_level_key_suggests_the_right_one():
    data = _base()
    data["sed"] = 3
    with pytest.raises(ConfigError, match=r"'sed' \(did you mean 'seed'\?\)"):
        config_from_dict(data)


def test_wrong_section_key_suggests_the_right_one():
    with pytest.raises(ConfigError, match=r"'iteratons' \(did you mean 'iterations'\?\) in section 'game'"):
        load_config(CONFIGS / "arima_quick.yaml", ["game.iteratons=3"])


def test_wrong_component_argument_suggests_the_right_one():
    with pytest.raises(ConfigError, match=r"'hiden_size' \(did you mean 'hidden_size'\?\)"):
        load_config(CONFIGS / "arima_quick.yaml", ["forecaster.hiden_size=8"])


def test_wrong_component_name_suggests_the_registered_one():
    with pytest.raises(UnknownComponentError, match=r"no forecaster named 'mpl'.*Did you mean 'mlp'"):
        load_config(CONFIGS / "arima_quick.yaml", ["forecaster.name=mpl"])
    with pytest.raises(UnknownComponentError, match=r"Did you mean 'alternating_adam'"):
        load_config(CONFIGS / "arima_quick.yaml", ["solver.name=alternating_adm"])


def test_wrong_scheme_and_condition_names_get_suggestions():
    with pytest.raises(ConfigError, match=r"unknown scheme 'robst' \(did you mean 'robust'\?\)"):
        load_config(CONFIGS / "arima_quick.yaml", ["schemes.run=[original, robst]"])
    with pytest.raises(ConfigError, match=r"unknown condition 'odd' \(did you mean 'ood'\?\)"):
        load_config(CONFIGS / "arima_quick.yaml", ["evaluation.conditions=[odd]"])
    with pytest.raises(ConfigError, match=r"did you mean 'bootstrap'"):
        load_config(CONFIGS / "arima_quick.yaml", ["evaluation.ci=botstrap"])


def test_overrides_are_parsed_as_yaml():
    parsed = parse_overrides(["game.iterations=7", "game.tol=1e-4", "game.batch_size=null", "schemes.run=[original, robust]",
                              "forecaster.name=lstm"])
    assert parsed == [(["game", "iterations"], 7), (["game", "tol"], 1e-4), (["game", "batch_size"], None),
                      (["schemes", "run"], ["original", "robust"]), (["forecaster", "name"], "lstm")]
    cfg = load_config(CONFIGS / "arima_quick.yaml", ["game.iterations=7", "game.tol=1e-4", "dataset.n_train=32"])
    assert cfg.game.iterations == 7 and cfg.game.tol == 1e-4 and cfg.dataset.args["n_train"] == 32
    out = apply_overrides({"a": {"b": 1}}, ["a.c.d=2"])
    assert out == {"a": {"b": 1, "c": {"d": 2}}}
    with pytest.raises(ConfigError, match="key.sub=value"):
        parse_overrides(["game.iterations"])
    with pytest.raises(ConfigError, match="not a section"):
        apply_overrides({"seed": 0}, ["seed.x=1"])


def test_types_and_values_are_checked():
    with pytest.raises(ConfigError, match="game.iterations must be an integer, got 'many'"):
        load_config(CONFIGS / "arima_quick.yaml", ["game.iterations=many"])
    with pytest.raises(ConfigError, match="game.lambda_a must be ≥ 0"):
        load_config(CONFIGS / "arima_quick.yaml", ["game.lambda_a=-1"])
    with pytest.raises(ConfigError, match="must include 'robust'|schemes.run has no 'robust'"):
        load_config(CONFIGS / "arima_quick.yaml", ["schemes.run=[original, random]"])
    with pytest.raises(ConfigError, match="set by the runner"):
        load_config(CONFIGS / "arima_quick.yaml", ["forecaster.horizon=3"])
    data = _base()
    del data["solver"]
    with pytest.raises(ConfigError, match="missing required section or key 'solver'"):
        config_from_dict(data)


@pytest.mark.parametrize("run, extra", [(["original", "robust_pgd"], False), (["original", "data_added"], True),
                                        (["original", "robust_pgd_added"], True)])
def test_schemes_that_train_on_fresh_draws_get_the_extra_split(run, extra):
    """``robust_pgd_added`` attacks Data Added's fresh draws, so it needs the ``extra`` split even
    when Data Added itself does not run (it failed with KeyError: 'extra' before)."""
    from robustgame.runner.build import needed_splits

    cfg = load_config(CONFIGS / "lane_change_residual.yaml", [f"schemes.run=[{','.join(run)}]",
                                                              "evaluation.conditions=[original,ood]"])
    assert ("extra" in needed_splits(cfg)) is extra


@pytest.mark.parametrize("override, now", [
    ("schemes.noise_std=0.5", "random.noise_std"), ("schemes.noise_channels=all", "random.noise_channels"),
    ("schemes.oracle=null", "oracle.data"), ("schemes.options={robust_pgd: {}}", "a top-level section named after"),
])
def test_a_moved_key_is_a_named_error_that_says_where_it_is_now(override, now):
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=rf"^{key} has moved: it is now {now}"):
        load_config(CONFIGS / "arima_quick.yaml", [override])


def test_the_moved_keys_read_from_their_new_sections():
    cfg = load_config(CONFIGS / "arima_quick.yaml", ["random.noise_std=0.5", "random.noise_channels=adversary",
                                                     "oracle.data={split: ood, dataset: {seed: 5}}"])
    assert cfg.section("random").noise_std == 0.5 and cfg.random.noise_channels == "adversary"
    assert cfg.section("oracle").data.split == "ood" and cfg.oracle.data.dataset == {"seed": 5}
    again = config_from_dict(cfg.to_dict())  # the owned sections sit at the top level of the saved file
    assert again.to_dict() == cfg.to_dict() and again.to_dict()["random"]["noise_std"] == 0.5
    assert "sections" not in cfg.to_dict()


def test_figure_conditions_name_the_runs_conditions():
    cfg = load_config(CONFIGS / "arima_quick.yaml", ["evaluation.figure_conditions=[ood, attack, noisier]"])
    assert cfg.evaluation.figure_conditions == ["ood", "attack", "noisier"]  # a condition and an extra set
    assert load_config(CONFIGS / "arima_quick.yaml").evaluation.figure_conditions is None  # default: all
    with pytest.raises(ConfigError, match=r"'atack' \(did you mean 'attack'\?\) in evaluation.figure_conditions"):
        load_config(CONFIGS / "arima_quick.yaml", ["evaluation.figure_conditions=[atack]"])
    with pytest.raises(ConfigError, match="more than once"):
        load_config(CONFIGS / "arima_quick.yaml", ["evaluation.figure_conditions=[ood, ood]"])
    with pytest.raises(ConfigError, match="is empty"):
        load_config(CONFIGS / "arima_quick.yaml", ["evaluation.figure_conditions=[]"])
