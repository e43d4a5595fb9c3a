"""A run killed before its first checkpoint leaves a folder that a new run reclaims and that
``--resume`` restarts from scratch, with no stray temporary files (issue: the folder used to be
refused by both, and an empty ``checkpoints/.latest.pt.*.tmp.pt`` stayed behind)."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from robustgame.cli import main
from robustgame.errors import RunFolderError

TINY = ["dataset.n_train=32", "dataset.n_test=12", "dataset.n_ood=12", "dataset.n_extra=32", "real=null",
        "evaluation.conditions=[original]", "evaluation.extra={}", "schemes.run=[original]", "pretrain.epochs=2",
        "finetune.epochs=1", "selection.data=null", "equilibrium.enabled=false"]


def _killed_run(out: Path) -> None:
    """``robustgame run`` killed (SIGKILL) after it claimed the folder, wrote its log and saved its
    configuration, in the middle of writing its first checkpoint."""
    script = textwrap.dedent(f"""
        import os, signal, sys
        import robustgame.runner.rundir as rundir

        def killed_while_saving(self, state):
            (self.path / "checkpoints").mkdir(parents=True, exist_ok=True)
            (self.path / "checkpoints" / ".latest.pt.abc123.tmp.pt").write_bytes(b"")  # what atomic_path leaves
            os.kill(os.getpid(), signal.SIGKILL)

        rundir.RunDir.save_checkpoint = killed_while_saving
        from robustgame.cli import main
        sys.exit(main(["run", "configs/arima_quick.yaml", "--out", {str(out)!r}, "--no-progress", *{TINY!r}]))
    """)
    res = subprocess.run([sys.executable, "-c", script], cwd=Path(__file__).resolve().parents[2],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == -9, res.stderr[-2000:]
    assert (out / "checkpoints" / ".latest.pt.abc123.tmp.pt").is_file()
    assert not (out / "checkpoints" / "latest.pt").exists()


def test_a_new_run_reclaims_the_folder_of_one_killed_before_its_first_checkpoint(tmp_path):
    out = tmp_path / "run"
    _killed_run(out)
    assert main(["run", "configs/arima_quick.yaml", "--out", str(out), "--no-progress", *TINY]) == 0
    assert json.loads((out / "results.json").read_text())["schemes"]["original"]["original"]["per_sample"]
    assert not list(out.rglob(".*.tmp*")), "the interrupted write's temporary file is still there"


def test_resume_restarts_a_run_killed_before_its_first_checkpoint_from_scratch(tmp_path):
    out, fresh = tmp_path / "run", tmp_path / "fresh"
    _killed_run(out)
    assert main(["run", "--out", str(out), "--resume", "--no-progress"]) == 0  # its saved config.yaml
    assert main(["run", "configs/arima_quick.yaml", "--out", str(fresh), "--no-progress", *TINY]) == 0
    a = json.loads((out / "results.json").read_text())["schemes"]
    b = json.loads((fresh / "results.json").read_text())["schemes"]
    assert a["original"]["original"]["per_sample"] == b["original"]["original"]["per_sample"]
    assert not list(out.rglob(".*.tmp*"))


def test_a_folder_of_someone_elses_files_is_still_refused(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "run.log").write_text("my own notes")  # named like ours, but no run of ours started here
    from robustgame.runner.rundir import RunDir

    with pytest.raises(RunFolderError, match="no run of robustgame's"):
        RunDir(out).check_new()
