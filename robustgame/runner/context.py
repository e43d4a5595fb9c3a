"""What every phase shares: the run's state, step-wise loops with checkpoints, Ctrl-C.

A phase is a small object with a ``name`` and ``run(ctx)``; the experiment runs the phases in
order and checkpoints between them (:mod:`robustgame.runner.experiment`). A phase keeps what it
produces in its own section of :attr:`RunContext.state` (``models``, ``logs``, ``timing``,
``evaluation``, ...), which is what the checkpoint saves. A step-wise phase hands a *trainer*
(``step()``, ``done``, ``total``, ``position``, ``state_dict()``/``load_state_dict()``) to
:meth:`RunContext.run_steps`, which checkpoints inside the phase every ``checkpoint.every_s``
seconds and on Ctrl-C, and resumes it bit for bit.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Protocol

import numpy as np
import torch
from tqdm.auto import tqdm

from robustgame.errors import ConfigError
from robustgame.runner.build import Experiment
from robustgame.seeding import seed_for
from robustgame.runner.checkpoint import rng_state, set_rng_state
from robustgame.runner.progress import progress_bar

__all__ = ["Phase", "RunContext", "RunInterrupted", "StopFlag", "log"]

log = logging.getLogger("robustgame.runner")


class RunInterrupted(KeyboardInterrupt):
    """The run stopped on Ctrl-C (or a requested stop) after saving a checkpoint."""

    def __init__(self, out_dir: Path, phase: str, position: int, checkpoint: str = "checkpoints/latest.pt") -> None:
        super().__init__(f"interrupted in phase {phase!r} at step {position}; the checkpoint is in "
                         f"{out_dir / checkpoint}. Continue with: robustgame run --out {out_dir} --resume")
        self.out_dir, self.phase, self.position = out_dir, phase, position


class StopFlag:
    """SIGINT handler: the first Ctrl-C asks the loop to stop after the current step."""

    def __init__(self) -> None:
        self.requested = False

    @contextmanager
    def installed(self) -> Iterator["StopFlag"]:
        if threading.current_thread() is not threading.main_thread():
            yield self
            return

        def handler(signum, frame):  # noqa: ARG001
            if self.requested:
                raise KeyboardInterrupt
            self.requested = True
            tqdm.write("Ctrl-C: finishing the current step, saving a checkpoint, then stopping "
                       "(press again to stop at once and keep the last checkpoint)")

        old = signal.signal(signal.SIGINT, handler)
        try:
            yield self
        finally:
            signal.signal(signal.SIGINT, old)


class Phase(Protocol):
    """One phase of an experiment."""

    name: str

    def run(self, ctx: "RunContext") -> None:
        """Do the phase's work, keeping its results in ``ctx.state``."""


class RunContext:
    """The state of one run, shared by its phases (the driver's :class:`~robustgame.context.RunView`).

    Attributes:
        exp: the experiment built once (:class:`~robustgame.runner.build.Experiment`).
        state: what the checkpoint saves: ``done`` (finished phases), ``models`` (state dicts
            by scheme, plus ``pretrained``), ``left`` (what schemes leave for others), ``logs``,
            ``timing``, ``current`` (an unfinished phase's trainer state), ``evaluation``,
            ``diagnostics``, ...
        save: ``() -> None``, writes the checkpoint.
        metrics: ``(phase, row) -> None``, records one step's metrics (``metrics.csv``).
    """

    def __init__(self, exp: Experiment, state: dict[str, Any], out: Path, save: Callable[[], None],
                 metrics: Callable[[str, int, dict], None], progress: bool,
                 stop_after: tuple[str, int] | None, flag: StopFlag) -> None:
        self.exp, self.state, self.out, self.save = exp, state, out, save
        self.metrics, self.progress, self.stop_after, self.flag = metrics, progress, stop_after, flag

    @property
    def cfg(self):
        return self.exp.cfg

    @property
    def models(self) -> dict[str, Any]:
        return self.state["models"]

    @property
    def logs(self) -> dict[str, Any]:
        return self.state["logs"]

    def leave(self, scheme: str, key: str, value: Any) -> None:
        """Keep ``value`` for other schemes and conditions (saved with the checkpoint)."""
        self.state["left"].setdefault(scheme, {})[key] = value

    def left(self, scheme: str, key: str) -> Any:
        """What ``scheme`` left under ``key``."""
        try:
            return self.state["left"][scheme][key]
        except KeyError:
            have = {s: sorted(v) for s, v in self.state["left"].items()}
            raise KeyError(f"scheme {scheme!r} left nothing under {key!r} in this run (left: {have})") from None

    def note(self, msg: str) -> None:
        log.info(msg)
        if self.progress:
            tqdm.write(msg)

    def seed_phase(self, name: str) -> None:
        """Seed the global generators for a phase, from the run's seed and the phase's name."""
        torch.manual_seed(seed_for(self.cfg.seed, name))
        np.random.seed(seed_for(self.cfg.seed, name) % 2**32)

    def _stop_requested(self, name: str, position: int) -> bool:
        return self.flag.requested or (self.stop_after is not None and self.stop_after == (name, position))

    def run_steps(self, name: str, trainer) -> None:
        """Step ``trainer`` until done, resuming a checkpointed position of phase ``name``."""
        cur = self.state["current"]
        elapsed_before = 0.0
        if cur is not None and cur["phase"] == name:
            trainer.load_state_dict(cur["trainer"])
            if trainer.position > trainer.total:
                raise ConfigError(f"phase {name!r} already ran {trainer.position} steps, more than the {trainer.total} "
                                  f"the configuration now asks for; resume with at least {trainer.position}")
            set_rng_state(cur["rng"])
            elapsed_before = float(cur["elapsed_s"])
            self.note(f"[{name}] resuming at step {trainer.position}/{trainer.total}")
        else:
            self.seed_phase(name)
        t0 = time.perf_counter()
        last_save = time.monotonic()

        def snapshot() -> None:
            self.state["current"] = {"phase": name, "trainer": trainer.state_dict(), "rng": rng_state(),
                                     "elapsed_s": elapsed_before + time.perf_counter() - t0}
            self.save()

        bar = progress_bar(total=trainer.total, initial=trainer.position, desc=name, disable=not self.progress,
                           dynamic_ncols=True, leave=False)
        try:
            while not trainer.done:
                row = trainer.step()
                bar.update(1)
                self.metrics(name, trainer.position, row)
                if "game_cost" in row:
                    bar.set_postfix(J=f"{row['game_cost']:.4g}", gf=f"{row.get('grad_norm_min', float('nan')):.2e}",
                                    refresh=False)
                    if trainer.position % 25 == 0 or trainer.position == 1:
                        log.info("[%s] step %d: %s", name, trainer.position,
                                 ", ".join(f"{k}={v:.6g}" for k, v in row.items()))
                else:
                    bar.set_postfix(loss=f"{row['loss']:.4g}", refresh=False)
                    log.info("[%s] epoch %d: loss=%.6g", name, trainer.position, row["loss"])
                if self._stop_requested(name, trainer.position) and not trainer.done:
                    snapshot()
                    raise RunInterrupted(self.out, name, trainer.position)
                if time.monotonic() - last_save >= self.cfg.checkpoint.every_s and not trainer.done:
                    snapshot()
                    last_save = time.monotonic()
        finally:
            bar.close()
        self.state["timing"][name] = elapsed_before + time.perf_counter() - t0
        self.state["current"] = None

    def finish(self, name: str) -> None:
        """Mark phase ``name`` done and checkpoint; honour a pending stop request."""
        self.state["done"].append(name)
        self.save()
        self.note(f"[{name}] done in {self.state['timing'].get(name, 0.0):.1f} s")
        if self.flag.requested or (self.stop_after is not None and self.stop_after == (name, -1)):
            raise RunInterrupted(self.out, name, -1)

    def timed(self, name: str):
        """``with ctx.timed(name):`` records the block's wall time under ``timing[name]``."""
        return _Timed(self.state["timing"], name)


class _Timed:
    def __init__(self, timing: dict, name: str) -> None:
        self.timing, self.name = timing, name

    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.timing[self.name] = time.perf_counter() - self.t0
        return False
