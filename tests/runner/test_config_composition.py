"""Configurations read by OmegaConf: shipped names from Python, ``defaults:`` composition,
``${...}`` interpolation, component arguments typed by their signatures and filled in with their
defaults, safe YAML, and the run folder's resolved ``config.yaml`` beside ``overrides.yaml``."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest
import yaml

import robustgame
from robustgame.configuration.loader import config_from_dict, load_config, read_config_file
from robustgame.errors import ConfigError

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
QUICK = CONFIGS / "arima_quick.yaml"
#: arima_quick shrunk to seconds (as tests/runner/conftest.py's TINY)
SMALL = ["dataset.n_train=48", "dataset.n_test=24", "dataset.n_ood=24", "dataset.n_extra=48",
         "dataset.real_series=[nile]", "pretrain.epochs=2", "pretrain.batch_size=16", "finetune.epochs=1",
         "game.iterations=3", "evaluation.n_trajectories=2", "selection.data=null"]


def test_load_config_takes_the_shipped_names_as_the_command_line_does(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # outside a checkout: no configs/ folder here
    by_name = robustgame.load_config("arima_quick", ["game.iterations=7"])
    assert by_name.to_dict() == load_config(QUICK, ["game.iterations=7"]).to_dict()
    assert by_name.game.iterations == 7 and by_name.name == "arima_quick"
    assert robustgame.load_config("arima_quick.yaml").to_dict() == load_config(QUICK).to_dict()
    assert Path(by_name.origin["config"]).resolve() == QUICK.resolve()  # the packaged file
    assert by_name.origin["overrides"] == ["game.iterations=7"]
    with pytest.raises(ConfigError, match="'arima_quik' does not exist"):
        robustgame.load_config("arima_quik")


def test_defaults_compose_a_shipped_config_and_later_keys_win(tmp_path):
    base = yaml.safe_load(QUICK.read_text())
    (tmp_path / "wide.yaml").write_text("defaults: [arima_quick]\nforecaster: {hidden_size: 128}\n"
                                        "game: {iterations: 3}\n")
    (tmp_path / "wider.yaml").write_text("defaults: [wide.yaml]\nname: wider\nforecaster: {num_layers: 3}\n"
                                         "schemes: {run: [original, robust]}\n")
    cfg = load_config(tmp_path / "wider.yaml")
    # arima_quick's keys, then wide.yaml's over them, then wider.yaml's over both
    assert cfg.forecaster.name == base["forecaster"]["name"] == "mlp"
    assert (cfg.forecaster.args["hidden_size"], cfg.forecaster.args["num_layers"]) == (128, 3)
    assert cfg.game.iterations == 3 and cfg.game.lambda_f == base["game"]["lambda_f"]
    assert cfg.name == "wider" and cfg.schemes.run == ["original", "robust"]  # a list is replaced, not merged
    assert cfg.dataset.args["n_train"] == base["dataset"]["n_train"]
    # overrides apply after composition
    assert load_config(tmp_path / "wider.yaml", ["forecaster.hidden_size=5"]).forecaster.args["hidden_size"] == 5


def test_a_component_section_naming_another_component_replaces_the_earlier_one(tmp_path):
    (tmp_path / "lstm.yaml").write_text("defaults: [arima_quick]\nforecaster: {name: lstm}\n")
    cfg = load_config(tmp_path / "lstm.yaml")
    lstm = inspect.signature(robustgame.registry.spec("forecaster", "lstm").factory).parameters
    # the mlp's hidden_size: 64 and num_layers: 2 are not carried over to the lstm: its own defaults are
    assert cfg.forecaster.name == "lstm"
    assert cfg.forecaster.args["hidden_size"] == lstm["hidden_size"].default


def test_defaults_errors_are_named(tmp_path):
    (tmp_path / "a.yaml").write_text("defaults: [b.yaml]\n")
    (tmp_path / "b.yaml").write_text("defaults: [a.yaml]\n")
    with pytest.raises(ConfigError, match=r"defaults form a cycle: a.yaml -> b.yaml -> a.yaml"):
        load_config(tmp_path / "a.yaml")
    (tmp_path / "c.yaml").write_text("defaults: {arima_quick: 1}\n")
    with pytest.raises(ConfigError, match="defaults must be a list of the configurations it extends"):
        load_config(tmp_path / "c.yaml")
    (tmp_path / "d.yaml").write_text("defaults: [no_such_config]\n")
    with pytest.raises(ConfigError, match="'no_such_config' does not exist"):
        load_config(tmp_path / "d.yaml")


def test_interpolations_are_resolved_when_read_with_their_keys_types():
    cfg = load_config(QUICK, ["forecaster.hidden_size=17", "adversary.hidden_size=${forecaster.hidden_size}",
                              "game.iterations=${dataset.n_test}", "pgd.lr=${pretrain.lr}", "name=run_${seed}"])
    assert cfg.adversary.args["hidden_size"] == 17
    assert cfg.game.iterations == yaml.safe_load(QUICK.read_text())["dataset"]["n_test"]
    assert cfg.pgd.lr == cfg.pretrain.lr  # a fixed section's default counts, given in the file or not
    assert cfg.name == "run_0"
    # the resolved values are what the configuration holds: no interpolation is left to the build
    assert "${" not in yaml.safe_dump(cfg.to_dict())
    literal = load_config(QUICK, ["name=a\\${b}"])  # escaped: a literal ${
    assert literal.name == "a${b}" and config_from_dict(literal.to_dict()).name == "a${b}"  # and saved so


def test_an_unresolvable_interpolation_is_a_named_error_when_read(capsys):
    with pytest.raises(ConfigError, match=r"adversary.hidden_size: the interpolation '\$\{forecaster.hiden_size\}' "
                                          r"names no key 'forecaster.hiden_size' \(did you mean "
                                          r"'forecaster.hidden_size'\?\)"):
        load_config(QUICK, ["adversary.hidden_size=${forecaster.hiden_size}"])
    with pytest.raises(ConfigError, match="game.iterations must be an integer, got '\\$\\{name\\}'"):
        load_config(QUICK, ["game.iterations=${name}"])  # resolved, then typed
    with pytest.raises(ConfigError, match="calls a resolver; a configuration is data"):
        load_config(QUICK, ["name=${oc.env:HOME}"])
    from robustgame.cli import main

    assert main(["config", "arima_quick", "adversary.hidden_size=${forecaster.nope}"]) == 2
    err = capsys.readouterr().err
    assert "names no key 'forecaster.nope'" in err and "Traceback" not in err


@pytest.mark.parametrize("override, message", [
    ("forecaster.hidden_size=abc", r"forecaster.hidden_size must be an integer, got 'abc'"),
    ("forecaster.hidden_size=2.5", r"forecaster.hidden_size must be an integer, got 2.5"),
    ("dataset.sigma=[1]", r"dataset.sigma must be a number, got \[1\]"),
    ("forecaster.hiden_size=8", r"'hiden_size' \(did you mean 'hidden_size'\?\) in section 'forecaster'"),
])
def test_a_bad_component_argument_is_an_error_when_read_and_from_robustgame_config(override, message, capsys):
    with pytest.raises(ConfigError, match=message):
        load_config(QUICK, [override])
    from robustgame.cli import main

    assert main(["config", "arima_quick", override]) == 2
    assert override.split("=")[0].split(".")[1] in capsys.readouterr().err


def test_component_defaults_are_filled_in_except_what_the_runner_fills():
    from robustgame.datasets.arima import ArimaDataset

    cfg = load_config(QUICK)
    params = inspect.signature(ArimaDataset).parameters
    assert cfg.dataset.args["history_len"] == params["history_len"].default  # not in the file: its default
    assert cfg.dataset.args["mu_range"] == list(params["mu_range"].default)
    assert "seed" not in cfg.dataset.args  # the run's seed, when the file leaves it out
    assert "channel_mask" not in cfg.adversary.args  # the dataset's adversary channels, likewise
    assert "history_len" not in cfg.forecaster.args  # derived from the data
    assert config_from_dict(cfg.to_dict()).to_dict() == cfg.to_dict()


@pytest.mark.parametrize("override, message", [
    ("game=3", r"^game must be a mapping of \['lambda_f', .*\], got 3"),
    ("game=null", r"^game must be a mapping of \['lambda_f', .*\], got None"),
    ("selection.data=3", r"^selection.data must be a mapping, got 3"),
    ("schemes.run=abc", r"^schemes.run must be a list, got 'abc'"),
    ("equilibrium.enabled=maybe", r"^equilibrium.enabled must be true or false, got 'maybe'"),
    ("threads=1.5", r"^threads must be an integer, got 1.5"),
    ("pgd.bound=abc", r"^pgd.bound: 'abc' matches none of float \| list\[float\] \| None"),
    ("evaluation.extra={x: {dataset: {}}}", r"^evaluation.extra.x: missing required section or key 'split'"),
])
def test_omegaconfs_type_errors_read_as_the_rest_of_the_configurations_errors(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(QUICK, [override])


def test_python_tags_are_refused(tmp_path):
    for tag in ("!!python/object/apply:os.system [echo hi]", "!!python/object:builtins.dict {}",
                "!!python/object/apply:pathlib.Path [x]"):
        p = tmp_path / "evil.yaml"
        p.write_text(QUICK.read_text() + f"\nextra_tag: {tag}\n")
        with pytest.raises(ConfigError, match=r"not valid YAML.*could not determine a constructor"):
            read_config_file(p)
        with pytest.raises(ConfigError, match="could not determine a constructor"):
            load_config(QUICK, [f"name={tag}"])


def test_the_run_folder_holds_the_resolved_config_and_the_overrides_apart(tmp_path):
    from robustgame.runner import run_experiment

    (tmp_path / "small.yaml").write_text("defaults: [arima_quick]\nadversary: {hidden_size: '${forecaster.hidden_size}'}\n")
    overrides = [*SMALL, "schemes.run=[original, robust]", "evaluation.conditions=[original, ood]",
                 "evaluation.extra={}", "equilibrium.enabled=false", "forecaster.hidden_size=12"]
    out = tmp_path / "run"
    run_experiment(str(tmp_path / "small.yaml"), out, overrides=overrides, progress=False)
    saved = read_config_file(out / "config.yaml")
    assert saved["adversary"]["hidden_size"] == 12  # interpolated, after the override
    assert saved["forecaster"]["hidden_size"] == 12 and saved["dataset"]["history_len"] == 25  # a default
    assert "defaults" not in saved and "${" not in (out / "config.yaml").read_text()
    assert read_config_file(out / "overrides.yaml") == {"config": str(tmp_path / "small.yaml"),
                                                        "overrides": overrides}
    # the saved configuration reads back to the one that ran, and the run resumes from it
    assert config_from_dict(saved).to_dict() == saved
    assert run_experiment(None, out, resume=True, progress=False)["config"] == saved


def test_a_sweep_composes_defaults_relative_to_its_file(tmp_path, monkeypatch):
    """A sweep over a file whose ``defaults:`` names a file beside it reads that file, not one in
    the working directory (the sweep planner used the plain reader, which left ``defaults`` to be
    resolved against the process's working directory)."""
    from robustgame.sweeps.plan import plan_sweep

    folder = tmp_path / "configs"
    folder.mkdir()
    (folder / "base.yaml").write_text("defaults: [arima_quick]\nforecaster: {name: mlp, hidden_size: 24}\n")
    (folder / "child.yaml").write_text("defaults: [base.yaml]\ngame: {iterations: 7}\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # no base.yaml here
    plan = plan_sweep(folder / "child.yaml", "0-1", [], tmp_path / "out")
    assert [r.config["forecaster"]["hidden_size"] for r in plan.runs] == [24, 24]
    assert [r.config["game"]["iterations"] for r in plan.runs] == [7, 7]
    assert [r.config["seed"] for r in plan.runs] == [0, 1]
