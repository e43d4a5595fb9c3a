"""The sweep reads configuration like `run`, counts failed runs as failed, never clears a live run (issues 14, 16)."""

from __future__ import annotations

import ast
import multiprocessing as mp
from pathlib import Path

import pytest
import yaml

from robustgame.errors import ConfigError, RunLockedError
from robustgame.sweeps import run as sweep, summary as sweep_summary
from robustgame.runner.rundir import RunDir
from robustgame.sweeps.run import _clear, execute_run, load_plan, parse_grid, plan_sweep
from robustgame.sweeps.summary import summarize

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "configs" / "arima_quick.yaml"


def test_grid_values_are_read_like_a_configuration_file():
    assert parse_grid(["solver.lr_min=1e-3,2e-3"]) == {"solver.lr_min": [1e-3, 2e-3]}
    assert parse_grid(["game.lambda_f=.inf,2"]) == {"game.lambda_f": [float("inf"), 2]}
    with pytest.raises(ConfigError, match="aliases"):
        parse_grid(["controller.A=[&a [1.0], *a]"])


def test_a_swept_yaml_12_float_reaches_every_run_as_a_number(tmp_path):
    plan = plan_sweep(QUICK, "0-1", ["solver.lr_min=1e-3,2e-3"], tmp_path / "sw")
    assert len(plan.runs) == 4
    got = sorted({r.config["solver"]["lr_min"] for r in plan.runs})
    assert got == [1e-3, 2e-3] and all(isinstance(v, float) for v in got)


def test_the_sweep_reads_its_file_through_the_runs_loader(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"- not\n- a mapping\n")
    with pytest.raises(ConfigError, match="mapping of sections"):
        plan_sweep(bad, "0", [], tmp_path / "sw")
    bad.write_bytes(b"name: \xff\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        plan_sweep(bad, "0", [], tmp_path / "sw")
    text = QUICK.read_text() + "\nx: &a [1]\ny: *a\n"
    bad.write_text(text)
    with pytest.raises(ConfigError, match="aliases"):
        plan_sweep(bad, "0", [], tmp_path / "sw")


def test_the_saved_plan_round_trips(tmp_path):
    plan = plan_sweep(QUICK, "0", ["game.lambda_f=1e-1,2", "solver.lr_min=1e-3"], tmp_path / "sw")
    plan.out.mkdir(parents=True)
    (plan.out / "sweep.yaml").write_text(sweep.dump_config(plan.to_dict()))
    back = load_plan(plan.out)
    assert [r.config for r in back.runs] == [r.config for r in plan.runs]
    assert back.grid == {"game.lambda_f": [0.1, 2], "solver.lr_min": [1e-3]}


def _fail_with_checkpoint(run):
    rd = RunDir(run.out_dir)
    rd.write_config(run.config)
    rd.save_checkpoint({"done": ["pretrain"]})
    rd.write_text(rd.ERROR, "SolverFailedError: lr_min must be a finite number\n\ntraceback...")


def test_a_run_that_failed_after_its_first_checkpoint_counts_as_failed(tmp_path):
    plan = plan_sweep(QUICK, "0-1", ["game.lambda_f=1,2"], tmp_path / "sw")
    for run in plan.runs:
        _fail_with_checkpoint(run)
    summary = summarize(plan)
    assert (summary["n_finished"], summary["n_failed"], summary["n_missing"]) == (0, 4, 0)
    assert summary["failed"][0]["error"].startswith("SolverFailedError: lr_min")
    # and the failed run's checkpoint is still continued when the sweep starts again
    rd = RunDir(plan.runs[0].out_dir)
    assert rd.state(plan.runs[0].config) == "failed" and rd.resumable(plan.runs[0].config)


def _hold(path, ready, done):
    with RunDir(path).claim():
        ready.set()
        done.wait(30)


def test_a_folder_a_live_process_holds_is_never_cleared(tmp_path):
    run_dir = tmp_path / "run"
    ctx = mp.get_context("fork")
    ready, done = ctx.Event(), ctx.Event()
    p = ctx.Process(target=_hold, args=(run_dir, ready, done))
    p.start()
    try:
        assert ready.wait(30)
        (run_dir / "run.log").write_text("busy")
        with pytest.raises(RunLockedError, match=f"pid {p.pid}"):
            _clear(run_dir)
        assert (run_dir / "run.log").is_file()
    finally:
        done.set()
        p.join(30)
    _clear(run_dir)
    assert not run_dir.exists()


def test_a_worker_reports_a_held_folder_as_a_failure_not_a_crash(tmp_path):
    plan = plan_sweep(QUICK, "0", [], tmp_path / "sw")
    run = plan.runs[0]
    ctx = mp.get_context("fork")
    ready, done = ctx.Event(), ctx.Event()
    p = ctx.Process(target=_hold, args=(run.out_dir, ready, done))
    p.start()
    try:
        assert ready.wait(30)
        res = execute_run(run.config, str(run.out_dir), resume=False)
    finally:
        done.set()
        p.join(30)
    assert res["status"] == "failed" and res["error"].startswith("RunLockedError")


def test_sweep_and_summary_do_not_import_each_other():
    """No cycle, lazy imports included: the summary reads run folders through RunDir."""
    def imported(mod):
        tree = ast.parse(Path(mod.__file__).read_text())
        names = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
                names.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
        return names

    assert "robustgame.sweeps.run" not in imported(sweep_summary)
    assert not any(n.startswith("robustgame.sweeps.run") for n in imported(sweep_summary))
    assert "robustgame.sweeps.summary" in imported(sweep)  # one direction only
