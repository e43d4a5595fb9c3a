"""The second reliability battery, files read back and written: a finished run's files are never
overwritten, and results, model files and checkpoints of the wrong shape are named errors."""

import json
import shutil

import pytest
import torch

import robustgame as rg
from robustgame.cli import main
from robustgame.errors import CorruptFileError, UnknownComponentError
from robustgame.runner import run_experiment

TINY = ["dataset.n_train=32", "dataset.n_test=12", "dataset.n_ood=12", "dataset.n_extra=32", "real=null",
        "evaluation.conditions=[original]", "evaluation.extra={}", "schemes.run=[original, random]",
        "pretrain.epochs=2", "finetune.epochs=1", "selection.data=null", "equilibrium.enabled=false"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    from robustgame.configuration import load_config

    out = tmp_path_factory.mktemp("battery") / "run"
    run_experiment(load_config("configs/arima_quick.yaml", TINY), out, progress=False)
    return out


def _copy(run_dir, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(run_dir, out)
    return out


def test_export_never_overwrites_a_run_file_nor_an_existing_file_without_force(run_dir, tmp_path, capsys):
    before = (run_dir / "results.json").read_bytes()
    for target in ("results.json", "table.md", "models/random.pt"):
        assert main(["export", str(run_dir), "--scheme", "original", "-o", str(run_dir / target), "--force"]) == 2
        assert "is a file of the run" in capsys.readouterr().err
    assert (run_dir / "results.json").read_bytes() == before and main(["show", str(run_dir)]) == 0
    capsys.readouterr()
    mine = tmp_path / "model.pt"
    mine.write_text("my own file")
    assert main(["export", str(run_dir), "--scheme", "original", "-o", str(mine)]) == 2
    assert "exists; choose another -o, or pass --force" in capsys.readouterr().err
    assert mine.read_text() == "my own file"
    assert main(["export", str(run_dir), "--scheme", "original", "-o", str(mine), "--force"]) == 0
    assert rg.load_forecaster(mine) is not None


def test_export_of_a_scheme_name_that_is_a_path_is_refused(run_dir, tmp_path, capsys):
    assert main(["export", str(run_dir), "--scheme", "../../etc/x", "-o", str(tmp_path / "m.pt")]) == 2
    assert "is not a scheme name" in capsys.readouterr().err


def test_results_of_the_wrong_shape_are_named_errors(run_dir, tmp_path, capsys):
    out = _copy(run_dir, tmp_path)
    results = json.loads((out / "results.json").read_text())
    for bad, says in (([1, 2], "holds a list"),
                      ({**results, "schemes": {"original": {"original": {"mean": 1.0}}}}, "lacks mean, ci95 or per_sample"),
                      ({**results, "schemes": {**results["schemes"], "random": {}}}, "scheme 'random' has no conditions")):
        (out / "results.json").write_text(json.dumps(bad))
        assert main(["show", str(out)]) == 2
        err = capsys.readouterr().err
        assert "corrupt results" in err and says in err and "Traceback" not in err


def _model(run_dir) -> dict:
    return torch.load(run_dir / "models" / "original.pt", weights_only=True)


@pytest.mark.parametrize("change, says", [
    (lambda m: m.pop("args"), r"it lacks \['args'\]"),
    (lambda m: m.update(dtype="float16"), "dtype 'float16'"),
    (lambda m: m["args"].update(hidden_size=3), "do not make forecaster"),  # weights of another shape
])
def test_model_files_that_disagree_with_themselves_are_named_errors(run_dir, tmp_path, change, says):
    obj = _model(run_dir)
    change(obj)
    path = tmp_path / "bad.pt"
    torch.save(obj, path)
    with pytest.raises(CorruptFileError, match=says):
        rg.load_forecaster(path)


def test_a_run_has_no_forecaster_named_after_something_else(run_dir):
    run = rg.load_run(run_dir)
    with pytest.raises(UnknownComponentError, match="has no forecaster 'adversary'"):
        run.forecaster("adversary")


def test_resume_on_a_checkpoint_naming_an_unknown_phase_is_a_named_error(run_dir, tmp_path, capsys):
    out = _copy(run_dir, tmp_path)
    (out / "results.json").unlink()
    state = torch.load(out / "checkpoints" / "latest.pt", weights_only=True)
    state["done"] = ["pretrain", "finetune_nonexistent"]
    torch.save(state, out / "checkpoints" / "latest.pt")
    assert main(["run", "--out", str(out), "--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "names phases ['finetune_nonexistent'] that this run does not have" in err
