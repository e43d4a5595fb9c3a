"""The logger section: its type is checked when read, a missing backend is a named error before the
run folder exists."""

from __future__ import annotations

import sys

import pytest

from robustgame.cli import main
from robustgame.configuration import load_config
from robustgame.errors import ConfigError

CFG = "configs/arima_quick.yaml"


def test_a_misspelt_logger_type_is_refused_when_read_with_the_close_name():
    with pytest.raises(ConfigError, match=r"logger.type 'tensorbord' is not a logger \(did you mean 'tensorboard'\?\)"):
        load_config(CFG, ["logger={type: tensorbord}"])
    with pytest.raises(ConfigError, match=r"'wandb_kwarg' \(did you mean 'wandb_kwargs'\?\)"):
        load_config(CFG, ["logger={type: wandb, wandb_kwarg: {}}"])
    with pytest.raises(ConfigError, match="configures the wandb logger, but logger.type is 'csv'"):
        load_config(CFG, ["logger={type: csv, wandb_kwargs: {project: x}}"])
    with pytest.raises(ConfigError, match="give its type"):
        load_config(CFG, ["logger={name: x}"])
    assert load_config(CFG, ["logger={type: tensorboard}"]).logger == {"type": "tensorboard"}  # read, not run


@pytest.mark.parametrize("kind", ["tensorboard", "wandb", "mlflow"])
def test_a_missing_backend_is_a_named_error_and_leaves_no_folder(kind, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, kind, None)  # as if not installed: import raises ImportError
    out = tmp_path / "runs" / "r"
    assert main(["run", CFG, "--out", str(out), "--no-progress", f"logger.type={kind}"]) == 2
    err = capsys.readouterr().err
    assert f"logger.type '{kind}' needs the '{kind}' package" in err and f"robustgame[{kind}]" in err
    assert not out.exists() and not (tmp_path / "runs").exists()


def test_the_library_call_raises_the_same_config_error_before_claiming(tmp_path, monkeypatch):
    from robustgame.runner import run_experiment

    monkeypatch.setitem(sys.modules, "tensorboard", None)
    cfg = load_config(CFG, ["logger={type: tensorboard}"])
    with pytest.raises(ConfigError, match=r"pip install 'robustgame\[tensorboard\]'"):
        run_experiment(cfg, tmp_path / "r", progress=False)
    assert not (tmp_path / "r").exists()
