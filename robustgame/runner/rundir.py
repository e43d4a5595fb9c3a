"""One run folder: its layout, its lock, and the named errors of reading it back.

::

    rd = RunDir("runs/arima")
    with rd.claim():            # exclusive for this process until the block ends
        rd.check_new()          # inside the lock: refuse a folder holding a run, or the user's files
        rd.write_config(cfg.to_dict())
        rd.save_checkpoint(state)
        rd.write_json(rd.RESULTS, results)

Layout (names relative to the folder; :data:`RunDir.OUTPUT_FILES` lists them)::

    config.yaml  overrides.yaml  results.json  table.md  run.log  metrics.csv  costs.png  differences.png
    trajectories.png  training.png  checkpoints/latest.pt  models/<name>.pt  run.lock

``config.yaml`` is the configuration the run read, fully resolved: composed, interpolated, and
with every component's defaults written out; ``overrides.yaml`` is what it was read from (the
file, the command line's overrides, and those of each resume that changed a setting).

The lock is an ``fcntl.flock`` on ``run.lock``, which holds the holder's pid and host. The
kernel drops it when the process ends, however it ends, so a lock left by a dead process is
simply taken over; a live holder makes :meth:`RunDir.claim` raise :class:`RunLockedError`
naming its pid.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping

from robustgame.atomic_io import atomic_write_json, atomic_write_text
from robustgame.errors import ConfigError, CorruptFileError, RunFolderError, RunLockedError
from robustgame.plain import json_round_trip
from robustgame.results.report import RESULT_KEYS, config_as_json, results_problem
from robustgame.runner import checkpoint
from robustgame.configuration.loader import dump_config, read_config_file, safe_load

__all__ = ["RunDir", "RESULT_KEYS", "config_as_json", "same_config"]


def same_config(stored: Any, current: Any) -> bool:
    """Whether a finished run's stored configuration is ``current``: equal wherever both have a
    key; a key only ``current`` has is a setting added to the library after the run was made
    (its default is what the run did), so it does not make them differ."""
    if isinstance(stored, Mapping) and isinstance(current, Mapping):
        if any(k not in current for k in stored):
            return False
        return all(same_config(stored[k], current[k]) for k in stored)
    return stored == current




_MISSING = object()


def _flat(data: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(data, dict) and data:
        out: dict[str, Any] = {}
        for k, v in data.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: data}


class RunDir:
    """A run's output folder (``path``); nothing is created until something is written."""

    CONFIG = "config.yaml"
    OVERRIDES = "overrides.yaml"
    RESULTS = "results.json"
    TABLE = "table.md"
    LOG = "run.log"
    METRICS = "metrics.csv"
    CHECKPOINT = "checkpoints/latest.pt"
    MODELS = "models"
    LOCK = "run.lock"
    #: written first when a new run starts: a folder with it but no checkpoint is a run of ours
    #: stopped before its first checkpoint (killed, or a failed start), which a new run reclaims
    STARTED = ".robustgame-run"
    ERROR = "error.txt"  # what a failed sweep run leaves
    FIGURES = ("costs.png", "differences.png", "trajectories.png", "training.png")
    #: every name the runner writes; a folder holding one of them that is not a run of ours
    #: is the user's, and is never written into
    OUTPUT_FILES = (CONFIG, OVERRIDES, RESULTS, TABLE, LOG, METRICS, *FIGURES, CHECKPOINT, MODELS)

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock_fd: int | None = None

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    # -- paths ------------------------------------------------------------------------------
    @property
    def config_path(self) -> Path:
        return self.path / self.CONFIG

    @property
    def results_path(self) -> Path:
        return self.path / self.RESULTS

    @property
    def checkpoint_path(self) -> Path:
        return self.path / self.CHECKPOINT

    @property
    def log_path(self) -> Path:
        return self.path / self.LOG

    @property
    def metrics_path(self) -> Path:
        return self.path / self.METRICS

    @property
    def lock_path(self) -> Path:
        return self.path / self.LOCK

    def model_path(self, name: str) -> Path:
        """``models/<name>.pt``: one self-describing file per trained forecaster."""
        if not name or "/" in name or name.startswith("."):
            raise ValueError(f"a model name must be a plain file name, got {name!r}")
        return self.path / self.MODELS / f"{name}.pt"

    # -- what the folder holds ----------------------------------------------------------------
    def holds_run(self) -> bool:
        """A run of ours: ``config.yaml`` with a checkpoint, or a ``results.json``."""
        return (self.config_path.is_file() and self.checkpoint_path.is_file()) or self.results_path.is_file()

    def is_finished(self) -> bool:
        """``results.json`` parses and is complete: every :data:`RESULT_KEYS` key, and an entry
        with ``mean``, ``ci95`` and ``per_sample`` for every configured scheme × condition."""
        try:
            results = self.read_results()
        except (CorruptFileError, OSError):
            return False
        if not isinstance(results, dict) or any(k not in results for k in RESULT_KEYS):
            return False
        cfg, schemes = results["config"], results["schemes"]
        if not isinstance(cfg, dict) or not isinstance(schemes, dict):
            return False
        for s in (cfg.get("schemes") or {}).get("run", []):
            for c in (cfg.get("evaluation") or {}).get("conditions", []):
                entry = (schemes.get(s) or {}).get(c)
                if not isinstance(entry, dict) or not {"mean", "ci95", "per_sample"} <= set(entry):
                    return False
        return True

    def resumable(self, config: Mapping[str, Any] | None = None) -> bool:
        """A checkpoint and a readable ``config.yaml`` (equal to ``config``, as plain JSON data,
        when given).

        Raises:
            RunFolderError: the folder holds an unfinished run of another configuration.
        """
        if not (self.checkpoint_path.is_file() and self.config_path.is_file()):
            return False
        if config is None:
            return True
        try:
            saved = json.loads(json.dumps(self.read_config()))
        except ConfigError:
            return False  # nothing trustworthy to continue: the run starts again
        if saved != config:
            raise RunFolderError(f"{self.path} holds an unfinished run of another configuration; use another --out, "
                                 f"or delete the folder to start that run again")
        return True

    def state(self, config: Mapping[str, Any] | None = None) -> str:
        """``"finished"`` (see :meth:`is_finished`), ``"failed"`` (an ``error.txt``: the last
        attempt failed, whether or not it left a checkpoint), ``"resumable"`` (see
        :meth:`resumable`) or ``"new"``.

        Raises:
            RunFolderError: the folder holds a run of another configuration than ``config``.
        """
        if self.is_finished():
            if config is not None and not same_config(self.read_results()["config"], config_as_json(config)):
                raise RunFolderError(f"{self.path} holds a finished run of another configuration; a sweep restarted "
                                     f"in the same DIR must use the same configuration and overrides (or use "
                                     f"another --out)")
            return "finished"
        if (self.path / self.ERROR).is_file():
            return "failed"
        return "resumable" if self.resumable(config) else "new"

    def _foreign(self) -> list[str]:
        """Entries of the folder other than our lock file and start marker."""
        if not self.path.is_dir():
            return []
        return sorted(p.name for p in self.path.iterdir() if p.name not in (self.LOCK, self.STARTED))

    def started_before_checkpoint(self) -> bool:
        """A run of ours started here and stopped before its first checkpoint: the start
        marker, but no checkpoint and no ``results.json``."""
        return ((self.path / self.STARTED).is_file() and not self.checkpoint_path.is_file()
                and not self.results_path.is_file())

    def mark_started(self) -> None:
        """Record that a new run owns this folder (before it writes anything else)."""
        atomic_write_text(self.path / self.STARTED, json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                                                "time": time.time()}) + "\n")

    def remove_temporaries(self) -> list[Path]:
        """Remove what an interrupted atomic write left (``.<name>.*.tmp*`` beside the file it was
        to replace) in the folder and ``checkpoints/``; call it only while holding the folder."""
        removed = []
        for folder in (self.path, self.path / "checkpoints", self.path / self.MODELS):
            if folder.is_dir():
                for f in folder.iterdir():
                    if f.is_file() and f.name.startswith(".") and ".tmp" in f.name and f.name != self.STARTED:
                        f.unlink(missing_ok=True)
                        removed.append(f)
        return removed

    def check_new(self, force: bool = False) -> None:
        """Refuse to start a run here: the folder holds a run (resume it instead), is not a
        folder, or is non-empty without holding a run of ours (unless ``force``). Even with
        ``force``, a file named like one of ours (the user's own ``config.yaml``, ``table.md``)
        is never overwritten.

        Raises:
            RunFolderError: saying which, and what to do.
        """
        if self.path.exists() and not self.path.is_dir():
            raise RunFolderError(f"--out {str(self.path)!r} is a file, not a folder; choose a folder")
        if self.holds_run():
            raise RunFolderError(f"{self.path} already holds a run; pass --resume to continue it, or choose another "
                                 f"--out")
        if self.started_before_checkpoint():  # ours, stopped before anything worth keeping: reclaim it
            return
        entries = self._foreign()
        if not entries:
            return
        clash = sorted(set(entries) & {Path(n).parts[0] for n in self.OUTPUT_FILES})
        if clash:
            raise RunFolderError(f"{self.path} holds {', '.join(clash)} but no run of robustgame's; these would be "
                                 f"overwritten. Choose another --out (an empty or new folder)")
        if not force:
            shown = ", ".join(entries[:5]) + (f" and {len(entries) - 5} more" if len(entries) > 5 else "")
            raise RunFolderError(f"{self.path} is not empty ({shown}) and holds no run; choose an empty or new "
                                 f"--out, or force it (nothing there is overwritten)")

    def check_writable(self) -> None:
        """Create the folder if needed and make sure a file can be written in it.

        Raises:
            RunFolderError: the folder cannot be created or written (read-only, no permission).
        """
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".write-test.", dir=self.path)
            os.close(fd)
            os.unlink(tmp)
        except OSError as exc:
            raise RunFolderError(f"cannot write into the run folder {self.path}: {exc.strerror or exc}; choose a "
                                 f"writable --out") from None

    # -- the lock -------------------------------------------------------------------------------
    def holder(self) -> str | None:
        """Who holds the folder (``"pid 123 on host"``), or ``None`` when no live process does."""
        if not self.lock_path.is_file():
            return None
        try:
            fd = os.open(self.lock_path, os.O_RDONLY)
        except OSError:
            return None
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return self._describe_holder()
        finally:
            os.close(fd)  # closing drops the probe's shared lock
        return None

    def _describe_holder(self) -> str:
        # the holder writes its pid just after taking the lock: give it a moment to appear
        for _ in range(50):
            try:
                text = self.lock_path.read_text()
            except OSError:
                return "another process (its lock file is unreadable)"
            if text:
                break
            time.sleep(0.01)
        try:
            info = json.loads(text or "{}")
            return f"pid {info.get('pid', '?')} on {info.get('host', '?')}"
        except ValueError:
            return "another process (its lock file is unreadable)"

    @contextmanager
    def claim(self) -> Iterator["RunDir"]:
        """Hold the folder exclusively for the block (the run's life); released on exit.

        Check what the folder holds (:meth:`check_new`, :meth:`check_resume`) inside the block,
        so that no other process can start a run between the check and the start.

        Raises:
            RunLockedError: another live process holds it (its pid is named).
            RunFolderError: the folder cannot be written.
        """
        self.check_writable()
        while True:
            try:
                fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o666)
            except OSError as exc:
                raise RunFolderError(f"cannot create the lock file {self.lock_path}: {exc.strerror or exc}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise RunFolderError(f"cannot lock {self.lock_path}: {exc.strerror or exc}") from None
                raise RunLockedError(f"{self.path} is in use by {self._describe_holder()} (a run or sweep writing "
                                     f"there); wait for it to end, or choose another --out") from None
            # the file may have been removed by a holder that released it between our open and
            # flock: then we hold a lock on a name nobody sees; open the current file again
            try:
                same = os.fstat(fd).st_ino == os.stat(self.lock_path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname()}).encode())
        self._lock_fd = fd
        try:
            yield self
        finally:
            self._lock_fd = None
            try:
                os.unlink(self.lock_path)  # before unlocking, so a waiter re-opens the new file
            except OSError:
                pass
            os.close(fd)

    # -- reading back ---------------------------------------------------------------------------
    def read_config(self) -> dict[str, Any]:
        """``config.yaml`` as plain data (safe loader, no aliases).

        Raises:
            ConfigError: missing, not UTF-8, not YAML, or not a mapping of sections.
        """
        return read_config_file(self.config_path)

    def read_results(self) -> Any:
        """``results.json`` as plain data.

        Raises:
            FileNotFoundError: there is none (the run has not finished).
            CorruptFileError: it is not valid JSON (or not UTF-8).
        """
        p = self.results_path
        if not p.is_file():
            raise FileNotFoundError(f"{p} does not exist: is {self.path} the --out folder of a finished run?")
        try:
            results = json.loads(p.read_bytes().decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise CorruptFileError(f"corrupt results: {p}: {exc}; run the experiment again") from None
        problem = results_problem(results)
        if problem:
            raise CorruptFileError(f"corrupt results: {p}: {problem}; run the experiment again")
        return results

    def load_checkpoint(self) -> dict[str, Any]:
        """``checkpoints/latest.pt`` (read with ``weights_only=True``; see
        :func:`robustgame.runner.checkpoint.load_checkpoint` for the errors)."""
        return checkpoint.load_checkpoint(self.checkpoint_path)

    def check_resume(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """``(config.yaml's data, the checkpoint's state)`` of a run to continue, once it is sure
        that ``config.yaml`` is the configuration the checkpoint was written with (its
        ``state["config"]``, YAML text or data): a file edited by hand is refused rather than
        reported as if it had been used.

        Raises:
            RunFolderError: no checkpoint or ``config.yaml``, or the two disagree (the message
                lists the differing keys).
            ConfigError, CorruptFileError: either file is unreadable.
        """
        if not (self.checkpoint_path.is_file() and self.config_path.is_file()):
            if self.started_before_checkpoint():
                raise RunFolderError(f"cannot resume: the run in {self.path} stopped before its first checkpoint, so "
                                     f"there is nothing to continue; start it again (robustgame run CONFIG --out "
                                     f"{self.path}), which reuses the folder")
            raise RunFolderError(f"cannot resume: {self.path} has no {self.CHECKPOINT} and {self.CONFIG}; start the "
                                 f"run without --resume")
        data = self.read_config()
        state = self.load_checkpoint()
        stored = state.get("config")
        if isinstance(stored, str):
            stored = safe_load(stored)
        if stored is not None:
            a, b = _flat(json_round_trip(stored)), _flat(json_round_trip(data))
            changed = sorted(k for k in set(a) | set(b) if a.get(k, _MISSING) != b.get(k, _MISSING))
            if changed:
                shown = "; ".join(f"{k}: {a.get(k, '(absent)')!r} -> {b.get(k, '(absent)')!r}" for k in changed[:8])
                raise RunFolderError(f"cannot resume: {self.config_path} was changed after its checkpoint was written "
                                     f"({shown}); restore it, or pass the change as a resume override "
                                     f"(--resume key=value) where that setting may change, or start a new --out")
        return data, state

    # -- writing (atomic) -----------------------------------------------------------------------
    def save_checkpoint(self, state: Mapping[str, Any]) -> None:
        checkpoint.save_checkpoint(self.checkpoint_path, dict(state))

    def write_text(self, name: str, text: str) -> Path:
        path = self.path / name
        atomic_write_text(path, text)
        return path

    def write_json(self, name: str, data: Any) -> Path:
        path = self.path / name
        atomic_write_json(path, data)
        return path

    def write_config(self, data: Mapping[str, Any]) -> Path:
        """``config.yaml`` from plain data (written without YAML aliases, which reading refuses)."""
        return self.write_text(self.CONFIG, dump_config(data))

    def write_overrides(self, origin: Mapping[str, Any] | None = None, resumed: list[str] | None = None) -> Path:
        """``overrides.yaml``: the file and overrides the run was read from (``origin``, see
        :attr:`~robustgame.configuration.schema.ExperimentConfig.origin`), or, with ``resumed``,
        what it held plus the overrides of this resume."""
        path = self.path / self.OVERRIDES
        data = dict(origin or {})
        if resumed is not None:
            try:
                data = read_config_file(path) if path.is_file() else {}
            except ConfigError:  # unreadable: what this resume changed is still worth keeping
                data = {}
            data["resumed"] = [*data.get("resumed", []), list(resumed)]
        data.setdefault("config", None)
        data.setdefault("overrides", [])
        return self.write_text(self.OVERRIDES, dump_config(data))
