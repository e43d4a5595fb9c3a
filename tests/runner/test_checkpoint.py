"""Atomic writes, checkpoints without code execution, RNG states, and a real Ctrl-C."""

from __future__ import annotations

import os
import random
import signal
from pathlib import Path

import numpy as np
import pytest
import torch

from robustgame.errors import CorruptFileError
from robustgame.runner.checkpoint import (
    atomic_path, atomic_write_json, load_checkpoint, rng_state, save_checkpoint, set_rng_state,
)


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    target = tmp_path / "results.json"
    atomic_write_json(target, {"a": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text('{"a": 2, "trunc')
            raise RuntimeError("killed mid-write")
    assert target.read_text().strip() == '{\n "a": 1\n}'
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]  # no temporary left behind
    with pytest.raises(ValueError):  # NaN is not JSON
        atomic_write_json(target, {"a": float("nan")})
    assert '"a": 1' in target.read_text()


def test_checkpoints_load_with_weights_only_and_refuse_code(tmp_path):
    state = {"model": torch.nn.Linear(2, 3).state_dict(), "log": {"loss": [1.0, 0.5]}, "done": ["pretrain"],
             "current": None, "rng": rng_state()}
    save_checkpoint(tmp_path / "c.pt", state)
    back = load_checkpoint(tmp_path / "c.pt")
    torch.testing.assert_close(back["model"]["weight"], state["model"]["weight"])
    assert back["log"] == state["log"] and back["done"] == ["pretrain"]

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    torch.save({"x": Evil()}, tmp_path / "evil.pt")
    with pytest.raises(CorruptFileError, match=f"corrupt checkpoint: {tmp_path / 'evil.pt'}: .*(?i:weights only)"):
        load_checkpoint(tmp_path / "evil.pt")


def test_rng_state_round_trip_through_a_checkpoint(tmp_path):
    torch.manual_seed(3)
    np.random.seed(4)
    random.seed(5)
    save_checkpoint(tmp_path / "r.pt", {"rng": rng_state()})
    expected = (torch.rand(3), np.random.rand(3), [random.random() for _ in range(3)])
    torch.manual_seed(99)
    np.random.seed(99)
    random.seed(99)
    set_rng_state(load_checkpoint(tmp_path / "r.pt")["rng"])
    got = (torch.rand(3), np.random.rand(3), [random.random() for _ in range(3)])
    torch.testing.assert_close(got[0], expected[0])
    np.testing.assert_array_equal(got[1], expected[1])
    assert got[2] == expected[2]


def test_ctrl_c_saves_and_the_run_resumes(tmp_path, monkeypatch, tiny):
    """A real SIGINT during the game: the step finishes, a checkpoint is saved, RunInterrupted is
    raised; --resume then finishes the run."""
    from robustgame.runner import RunInterrupted, run_experiment
    from robustgame.schemes.trainers import GameTrainer

    original_step = GameTrainer.step

    def step_then_ctrl_c(self):
        row = original_step(self)
        if self.iteration == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return row

    monkeypatch.setattr(GameTrainer, "step", step_then_ctrl_c)
    # whatever the process had (Python's default, or SIG_IGN in a background job without job control)
    handler_before = signal.getsignal(signal.SIGINT)
    out = tmp_path / "run"
    cfg = tiny("equilibrium.enabled=false", "schemes.run=[original, robust]")
    with pytest.raises(RunInterrupted) as info:
        run_experiment(cfg, out, progress=False)
    assert info.value.phase == "robust" and info.value.position == 2
    saved = load_checkpoint(out / "checkpoints/latest.pt")
    assert saved["current"]["phase"] == "robust" and saved["current"]["trainer"]["iteration"] == 2
    monkeypatch.setattr(GameTrainer, "step", original_step)
    results = run_experiment(None, out, resume=True, progress=False)
    assert set(results["schemes"]) == {"original", "robust"}
    assert signal.getsignal(signal.SIGINT) is handler_before  # the handler is restored
    assert Path(out / "results.json").is_file()
