"""The command line: overrides anywhere, `config`, shipped configs, a fast --help, exit codes.

The experiment itself is replaced by a stub where only the command line is under test (the
runner's own tests run real experiments through the CLI, tests/runner/test_experiment.py).
"""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import robustgame
from robustgame import cli
from robustgame.cli import main

PACKAGE = Path(robustgame.__file__).resolve().parent


@pytest.fixture
def fake_run(monkeypatch):
    """Replace run_experiment by a recorder; returns the list of its calls."""
    import robustgame.runner.experiment as experiment
    import robustgame.results.report as report
    from robustgame.runner.progress import progress_enabled

    calls = []

    def run_experiment(config, out, overrides=(), resume=False, progress=True, **kw):
        calls.append({"config": config, "out": out, "overrides": list(overrides), "resume": resume,
                      "progress": progress, "global_progress": progress_enabled()})
        return {}

    monkeypatch.setattr(experiment, "run_experiment", run_experiment)
    monkeypatch.setattr(report, "format_table", lambda results: "")
    return calls


def test_overrides_may_come_after_options(fake_run, tmp_path):
    out = str(tmp_path / "r")
    assert main(["run", "arima_quick", "--out", out, "game.iterations=3", "--no-progress", "pretrain.epochs=2"]) == 0
    (call,) = fake_run
    assert call["overrides"] == ["game.iterations=3", "pretrain.epochs=2"]
    assert call["out"] == out


def test_a_misspelt_override_after_out_reaches_the_validator(tmp_path, capsys):
    # before: argparse refused it ("unrecognized arguments"); now the config loader names the key
    rc = main(["run", "arima_quick", "--out", str(tmp_path / "r"), "game.iteratons=3"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "iterations" in err and "unrecognized" not in err
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").iterdir())


def test_two_configs_and_unknown_options_are_refused(fake_run, tmp_path, capsys):
    assert main(["run", "arima_quick", "lane_change", "--out", str(tmp_path)]) == 2
    assert "lane_change" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["run", "arima_quick", "--out", str(tmp_path), "--bogus"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["list", "dataset", "extra=1"])  # list takes no overrides
    assert e.value.code == 2
    assert fake_run == []


def test_no_progress_turns_off_every_bar_during_the_command_only(fake_run, tmp_path):
    from robustgame.runner.progress import progress_bar, progress_enabled

    assert main(["run", "arima_quick", "--out", str(tmp_path / "a"), "--no-progress"]) == 0
    assert main(["run", "arima_quick", "--out", str(tmp_path / "b")]) == 0
    assert [(c["progress"], c["global_progress"]) for c in fake_run] == [(False, False), (True, True)]
    assert progress_enabled()
    assert progress_bar(total=3, disable=True).disable


def test_progress_switches(monkeypatch):
    from robustgame.runner.progress import no_progress, progress_bar, progress_enabled, set_progress

    with no_progress():
        assert progress_bar(range(3)).disable
    assert not progress_bar(range(3), file=open("/dev/null", "w")).disable
    monkeypatch.setenv("ROBUSTGAME_PROGRESS", "0")
    assert not progress_enabled()
    set_progress(True)
    try:
        assert progress_enabled()  # an explicit setting wins over the environment
    finally:
        set_progress(None)
    assert list(progress_bar(range(4))) == [0, 1, 2, 3]


def test_shipped_configs_are_found_inside_the_package(fake_run, tmp_path, monkeypatch, capsys):
    assert cli.CONFIG_DIR == PACKAGE / "configs"
    shipped = cli.shipped_configs()
    assert {"arima", "arima_quick", "lane_change"} <= set(shipped)
    monkeypatch.chdir(tmp_path)  # outside a checkout: no configs/ folder here
    assert Path(cli.resolve_config("arima_quick")) == PACKAGE / "configs" / "arima_quick.yaml"
    assert Path(cli.resolve_config("configs/arima.yaml")) == PACKAGE / "configs" / "arima.yaml"
    assert cli.resolve_config("elsewhere/arima.yaml") == "elsewhere/arima.yaml"  # not silently redirected
    assert main(["demo", "--no-progress"]) == 0
    assert Path(fake_run[0]["config"]) == PACKAGE / "configs" / "arima_quick.yaml"
    assert main(["list"]) == 0
    assert "arima_quick" in capsys.readouterr().out


def test_config_prints_values_and_defaults():
    from robustgame.datasets.arima import ArimaDataset
    from robustgame.configuration.loader import GameConfig
    from robustgame.configuration.view import config_rows, describe_config
    from robustgame.configuration.loader import load_config

    text = describe_config(cli.resolve_config("arima_quick"), ["game.iterations=7"])
    rows = {line.split("#")[0].strip(): line.split("#", 1)[1].strip() for line in text.splitlines()[1:]}
    file_data = yaml.safe_load((PACKAGE / "configs" / "arima_quick.yaml").read_text())
    n_default = inspect.signature(ArimaDataset).parameters["n_train"].default
    assert rows[f"dataset.n_train={file_data['dataset']['n_train']}"] == f"default {n_default}"
    assert rows["game.iterations=7"] == f"default {GameConfig().iterations}"
    assert rows["dataset.history_len=25"] == "default"  # not in the file: the signature's default
    assert rows["forecaster.history_len"].startswith("set by the runner")
    # the owned sections (a scheme's or condition's options) are top-level keys too, with their defaults
    from robustgame.conditions.attacked import AttackConfig
    from robustgame.schemes.options import InnerMaxConfig

    assert rows[f"pgd.iterations={file_data['pgd']['iterations']}"] == f"default {InnerMaxConfig().iterations}"
    steps = file_data["attack"]["steps"]
    assert rows[f"attack.steps={steps}"] == ("default" if steps == AttackConfig().steps
                                             else f"default {AttackConfig().steps}")
    assert f"random.noise_std={file_data['random']['noise_std']!r}" in rows
    assert not any(k.startswith("sections") for k in rows)
    # every line is an override that reads back to the same configuration
    cfg = load_config(cli.resolve_config("arima_quick"), ["game.iterations=7"])
    overrides = [k + "=" + v for k, v, note in config_rows(cfg) if v and not note.startswith("set by")
                 and note != "(passed through **kwargs)"]
    again = load_config(cli.resolve_config("arima_quick"), overrides).to_dict()
    before = cfg.to_dict()
    for section in ("dataset", "forecaster", "adversary", "controller", "solver"):
        # the overrides spell out every default too; the keys the file set must read back the same
        for k in set(again[section]) - set(before[section]):
            again[section].pop(k)
    assert again == before


def test_config_command_exit_codes(capsys):
    assert main(["config", "arima_quick", "game.iterations=7", "--changed"]) == 0
    out = capsys.readouterr().out
    assert "game.iterations=7" in out and "dataset.history_len" not in out
    assert main(["config", "arima_quick", "game.iteratons=7"]) == 2


def _one_error_line(err: str) -> str:
    # one message (YAML's may quote the offending lines below it), no traceback
    assert err.startswith("error: ") and err.count("error: ") == 1, err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("content, word", [
    (b"dataset: [unclosed\n", "YAML"),
    (b"\xff\xfe\x00bad", "UTF-8"),
    (b"- a\n- list\n", "mapping"),
])
def test_bad_files_exit_2_with_one_message(tmp_path, capsys, content, word):
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(content)
    assert main(["config", str(bad)]) == 2
    assert word in _one_error_line(capsys.readouterr().err)


def test_missing_and_unreadable_paths_exit_2(tmp_path, capsys):
    assert main(["run", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert "none.yaml" in _one_error_line(capsys.readouterr().err)
    assert main(["show", str(tmp_path)]) == 2
    _one_error_line(capsys.readouterr().err)


def test_os_errors_and_interrupts(monkeypatch, capsys):
    def denied(args):
        raise PermissionError(13, "Permission denied", "/ro/results.json")

    monkeypatch.setattr(cli, "_cmd_show", denied)
    assert main(["show", "x"]) == 2
    assert "/ro/results.json" in _one_error_line(capsys.readouterr().err)

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_cmd_show", interrupted)
    assert main(["show", "x"]) == 130

    def bug(args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(cli, "_cmd_show", bug)
    with pytest.raises(ZeroDivisionError):  # a bug keeps its traceback
        main(["show", "x"])


def test_export_passes_its_arguments_to_export_forecaster(monkeypatch):
    import robustgame.analysis as analysis

    seen = []
    monkeypatch.setattr(analysis, "export_forecaster", lambda run, scheme, path, force: seen.append((run, scheme, path)))
    assert main(["export", "somewhere", "--scheme", "random", "-o", "m.pt"]) == 0
    assert seen == [("somewhere", "random", "m.pt")]
    assert main(["export", "somewhere", "-o", "m.pt"]) == 0  # no default name: the run's headline scheme, later
    assert seen[-1] == ("somewhere", None, "m.pt")


def test_help_does_not_import_torch():
    code = ("import sys, contextlib, io\n"
            "import robustgame.cli as c\n"
            "with contextlib.redirect_stdout(io.StringIO()) as f:\n"
            "    try:\n        c.main(['--help'])\n    except SystemExit as e:\n        assert e.code == 0\n"
            "assert 'config' in f.getvalue()\n"
            "print(sorted(m for m in ('torch', 'tensordict', 'numpy', 'matplotlib') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_the_lazy_package_still_exports_its_names():
    assert robustgame.GameCost.__name__ == "GameCost"
    assert callable(robustgame.control_cost)
    for name in robustgame.__all__:  # every public name resolves, loaded lazily or not
        assert getattr(robustgame, name) is not None, name


def _results_json(tmp_path):
    """A run folder with a results.json the way report.build_results writes it (six schemes, nine conditions)."""
    import json

    import numpy as np

    from robustgame.results.report import build_results
    from robustgame.results.stats import summarize

    rng = np.random.default_rng(0)
    names = ["original", "data_added", "random", "robust", "robust_pgd", "oracle"]
    conds = ["original", "ood", "real", "adversarial", "attack", "closed_loop", "closed_loop_ood", "noisier",
             "heavier_ma"]
    roles = {"original": "baseline", "data_added": "baseline", "random": "baseline", "robust": "robust",
             "robust_pgd": "robust", "oracle": "reference"}
    schemes = {s: {c: summarize(rng.lognormal(i * 0.1, 1.0, 30), "t") for c in conds} for i, s in enumerate(names)}
    results = build_results({"name": "wide"}, schemes, {}, {"total": 1.0}, "two-sided", roles, ("original", "oracle"))
    (tmp_path / "results.json").write_text(json.dumps(results))
    return results


def test_show_prints_one_condition_and_a_compact_table(tmp_path, capsys):
    from robustgame.analysis.tables import COMPACT_WIDTH

    _results_json(tmp_path)
    assert main(["show", str(tmp_path)]) == 0
    wide = capsys.readouterr().out
    assert max(len(line) for line in wide.splitlines()) > COMPACT_WIDTH  # what --compact is for
    assert main(["show", str(tmp_path), "--condition", "attack"]) == 0
    one = capsys.readouterr().out
    assert "Fresh attack" in one and "OoD" not in one and "Closed loop" not in one
    header = next(line for line in one.splitlines() if line.startswith("| scheme |"))
    assert header.count("|") == 3  # the scheme column and the one condition
    assert main(["show", str(tmp_path), "--compact"]) == 0
    compact = capsys.readouterr().out
    assert max(len(line) for line in compact.splitlines()) <= COMPACT_WIDTH
    assert compact.count("| Fresh attack |") == 6 + 2 * 3  # a row per scheme, and per robust-baseline pair
    assert main(["show", str(tmp_path), "--condition", "atack"]) == 2
    assert "did you mean 'attack'?" in capsys.readouterr().err
