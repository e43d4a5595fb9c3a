"""RunDir: the lock, the user's folder, corrupt files, read-only folders (issue 16, data loss)."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from pathlib import Path

import pytest
import torch

from robustgame.errors import ConfigError, CorruptFileError, RunFolderError, RunLockedError
from robustgame.runner.rundir import RESULT_KEYS, RunDir


def _claim_and_hold(path, barrier, queue, hold_s):
    barrier.wait()  # both processes try at the same moment
    try:
        with RunDir(path).claim():
            queue.put(("won", os.getpid()))
            time.sleep(hold_s)
    except RunLockedError as exc:
        queue.put(("locked", str(exc)))
    except Exception as exc:  # pragma: no cover - reported to the test
        queue.put(("error", repr(exc)))


def test_two_processes_claiming_one_folder_exactly_one_wins(tmp_path):
    ctx = mp.get_context("fork")
    barrier, queue = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_claim_and_hold, args=(tmp_path / "run", barrier, queue, 1.5)) for _ in range(2)]
    for p in procs:
        p.start()
    got = sorted([queue.get(timeout=30) for _ in procs])
    for p in procs:
        p.join(30)
    assert [g[0] for g in got] == ["locked", "won"], got
    winner_pid = got[1][1]
    assert f"pid {winner_pid}" in got[0][1]  # the loser is told who holds the folder
    # released on exit: the folder can be claimed again, and the lock file is gone
    assert not (tmp_path / "run" / RunDir.LOCK).exists()
    with RunDir(tmp_path / "run").claim():
        pass


def test_a_claim_in_this_process_blocks_a_second_and_names_our_pid(tmp_path):
    rd = RunDir(tmp_path)
    with rd.claim():
        assert rd.holder() == f"pid {os.getpid()} on {os.uname().nodename}"
        with pytest.raises(RunLockedError, match=f"pid {os.getpid()}"):
            with RunDir(tmp_path).claim():
                pass
    assert rd.holder() is None


def test_a_stale_lock_of_a_dead_process_is_taken_over(tmp_path):
    ctx = mp.get_context("fork")
    p = ctx.Process(target=os._exit, args=(0,))  # a process that wrote a lock file and died
    p.start()
    p.join()
    (tmp_path / RunDir.LOCK).write_text(json.dumps({"pid": p.pid, "host": "x"}))
    rd = RunDir(tmp_path)
    assert rd.holder() is None
    with rd.claim():
        assert json.loads((tmp_path / RunDir.LOCK).read_text())["pid"] == os.getpid()


def test_the_users_folder_is_never_written_into(tmp_path):
    (tmp_path / "config.yaml").write_text("my: own\n")
    (tmp_path / "table.md").write_text("my table\n")
    rd = RunDir(tmp_path)
    assert not rd.holds_run()
    with pytest.raises(RunFolderError, match="config.yaml, table.md"):
        rd.check_new()
    with pytest.raises(RunFolderError, match="overwritten"):
        rd.check_new(force=True)  # forcing never overwrites a file named like ours
    assert (tmp_path / "config.yaml").read_text() == "my: own\n"
    other = tmp_path / "notes"
    other.mkdir()
    (other / "notes.txt").write_text("x")
    with pytest.raises(RunFolderError, match="not empty"):
        RunDir(other).check_new()
    RunDir(other).check_new(force=True)
    RunDir(tmp_path / "new").check_new()  # absent: fine
    (tmp_path / "new").mkdir()
    RunDir(tmp_path / "new").check_new()  # empty: fine


def test_a_folder_holding_a_run_is_refused_and_recognised(tmp_path):
    rd = RunDir(tmp_path)
    rd.write_config({"name": "x"})
    rd.save_checkpoint({"done": []})
    assert rd.holds_run() and not rd.is_finished()
    with pytest.raises(RunFolderError, match="--resume"):
        rd.check_new(force=True)
    assert rd.load_checkpoint() == {"done": []}
    assert rd.read_config() == {"name": "x"}


def _results():
    cfg = {"schemes": {"run": ["original", "robust"]}, "evaluation": {"conditions": ["ood"]}}
    entry = {"mean": 1.0, "ci95": [0.5, 1.5], "per_sample": [1.0]}
    r = {k: {} for k in RESULT_KEYS}
    r.update(config=cfg, schemes={"original": {"ood": entry}, "robust": {"ood": entry}})
    return r


def test_is_finished_needs_every_key_and_every_scheme_condition_entry(tmp_path):
    rd = RunDir(tmp_path)
    assert not rd.is_finished()
    r = _results()
    rd.write_json(rd.RESULTS, r)
    assert rd.is_finished()
    del r["schemes"]["robust"]
    rd.write_json(rd.RESULTS, r)
    assert not rd.is_finished()
    r = _results()
    del r["timing_s"]
    rd.write_json(rd.RESULTS, r)
    assert not rd.is_finished()
    rd.results_path.write_text('{"config": ')
    assert not rd.is_finished()
    with pytest.raises(CorruptFileError, match="corrupt results: .*results.json"):
        rd.read_results()


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 truncated zip", b"not a checkpoint at all", "tensor"])
def test_corrupt_checkpoints_get_a_named_error_naming_the_file(tmp_path, content):
    rd = RunDir(tmp_path)
    rd.checkpoint_path.parent.mkdir(parents=True)
    if content == "tensor":  # a valid torch file that is not a runner checkpoint
        torch.save(torch.zeros(3), rd.checkpoint_path)
    else:
        rd.checkpoint_path.write_bytes(content)
    with pytest.raises(CorruptFileError, match=f"^corrupt checkpoint: {rd.checkpoint_path}: "):
        rd.load_checkpoint()


def test_a_truncated_real_checkpoint_is_corrupt(tmp_path):
    rd = RunDir(tmp_path)
    rd.save_checkpoint({"w": torch.randn(1000), "done": ["pretrain"]})
    data = rd.checkpoint_path.read_bytes()
    rd.checkpoint_path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptFileError, match="corrupt checkpoint"):
        rd.load_checkpoint()


@pytest.mark.parametrize("text, match", [
    (b"- a\n- b\n", "mapping of sections.*list"),
    (b"42\n", "mapping of sections.*int"),
    (b"name: \xff\xfe\n", "not UTF-8"),
    (b"a: [1, 2\n", "not valid YAML"),
])
def test_a_bad_saved_config_gets_a_named_error(tmp_path, text, match):
    rd = RunDir(tmp_path)
    rd.config_path.write_bytes(text)
    with pytest.raises(ConfigError, match=match):
        rd.read_config()


def _try_write(path, queue):
    os.setgid(65534)
    os.setuid(65534)  # an unprivileged user, for whom the mode bits count
    try:
        RunDir(path).check_writable()
        queue.put("writable")
    except RunFolderError as exc:
        queue.put(f"RunFolderError: {exc}")
    except Exception as exc:  # pragma: no cover
        queue.put(repr(exc))


def _as_nobody(path):
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_try_write, args=(path, q))
    p.start()
    got = q.get(timeout=30)
    p.join(30)
    return got


def test_a_read_only_folder_is_refused_up_front(tmp_path):
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        try:
            with pytest.raises(RunFolderError, match="cannot write into the run folder"):
                RunDir(ro).check_writable()
            with pytest.raises(RunFolderError):
                with RunDir(ro).claim():
                    pass
        finally:
            ro.chmod(0o755)
        return
    # root ignores mode bits: check as an unprivileged user in a forked child, in a folder
    # that user can reach (pytest's tmp_path is root's own, mode 0700)
    base = Path(tempfile.mkdtemp(prefix="robustgame-ro-"))
    try:
        base.chmod(0o755)
        (base / "ro").mkdir(mode=0o555)
        (base / "ro").chmod(0o555)
        (base / "rw").mkdir()
        (base / "rw").chmod(0o777)
        assert _as_nobody(base / "rw") == "writable"  # the check itself is not what fails
        got = _as_nobody(base / "ro")
        assert got.startswith("RunFolderError: cannot write into the run folder"), got
        assert _as_nobody(base / "ro" / "sub").startswith("RunFolderError")  # cannot even be created
    finally:
        shutil.rmtree(base, ignore_errors=True)


def test_model_paths_stay_inside_models(tmp_path):
    rd = RunDir(tmp_path)
    assert rd.model_path("robust") == tmp_path / "models" / "robust.pt"
    for bad in ("", "../x", ".hidden"):
        with pytest.raises(ValueError):
            rd.model_path(bad)


def test_resume_refuses_a_config_edited_after_the_checkpoint(tmp_path):
    import yaml

    rd = RunDir(tmp_path)
    cfg = {"name": "x", "game": {"lambda_f": 2.0, "iterations": 10}}
    rd.write_config(cfg)
    rd.save_checkpoint({"config": yaml.safe_dump(cfg), "done": ["pretrain"]})
    data, state = rd.check_resume()
    assert data == cfg and state["done"] == ["pretrain"]
    edited = {"name": "x", "game": {"lambda_f": 5.0, "iterations": 10}}
    rd.write_config(edited)  # the user edits config.yaml by hand
    with pytest.raises(RunFolderError, match=r"changed after its checkpoint.*game\.lambda_f: 2\.0 -> 5\.0"):
        rd.check_resume()
    rd.write_config({**cfg, "seed": 3})
    with pytest.raises(RunFolderError, match=r"seed: '\(absent\)' -> 3"):
        rd.check_resume()
    with pytest.raises(RunFolderError, match="cannot resume: .* has no"):
        RunDir(tmp_path / "empty").check_resume()


def test_a_finished_run_whose_config_has_infinite_bounds_is_recognised_as_this_configurations(tmp_path):
    """results.json writes ±inf as "inf"/"-inf" (JSON has none): the sweep's comparison must too
    (a lane-change sweep with x_min: [-.inf, ...] once counted every finished run as failed)."""
    rd = RunDir(tmp_path)
    cfg = {"schemes": {"run": ["original", "robust"]}, "evaluation": {"conditions": ["ood"]},
           "controller": {"name": "mpc_native", "x_min": [float("-inf"), 0.0]}}
    r = _results()
    r["config"] = {**cfg, "controller": {"name": "mpc_native", "x_min": ["-inf", 0.0]}}
    rd.write_json(rd.RESULTS, r)
    assert rd.state(cfg) == "finished"
    other = {**cfg, "controller": {"name": "mpc_native", "x_min": [float("-inf"), 1.0]}}
    with pytest.raises(RunFolderError, match="another configuration"):
        rd.state(other)


def test_a_setting_added_to_the_library_after_a_run_does_not_make_it_another_configuration(tmp_path):
    rd = RunDir(tmp_path)
    r = _results()
    rd.write_json(rd.RESULTS, r)
    newer = {**r["config"], "evaluation": {**r["config"]["evaluation"], "closed_loop_steps": None}}
    assert rd.state(newer) == "finished"
    changed = {**r["config"], "evaluation": {"conditions": ["original"]}}
    with pytest.raises(RunFolderError, match="another configuration"):
        rd.state(changed)
