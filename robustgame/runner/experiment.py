"""The experiment driver: a run's phases in order, with checkpoints, resume and Ctrl-C.

The experiment is built once (:class:`~robustgame.runner.build.Experiment`) and run as a list of
phases (:func:`phases_for`), each checkpointed when it ends and every ``checkpoint.every_s``
seconds inside it:

1. ``pretrain`` — the forecaster, with MSE on the original training set;
2. every scheme of ``schemes.run`` (each a registered :class:`~robustgame.schemes.SchemeBase`),
   by stage: first those that need only the pre-trained forecaster, then the others;
3. ``evaluate`` — per-sample costs of every scheme on every registered condition of
   ``evaluation.conditions`` and each extra set (:mod:`robustgame.conditions`);
4. ``diagnostics`` — each scheme's own report on itself (the games' equilibrium checks);
5. the report: ``results.json``, ``table.md``, the figures, and one self-describing file per
   trained forecaster in ``models/`` (:mod:`robustgame.runner.phases.outputs`).

The driver never names a scheme or a condition: what is specific to one lives in its class.
Every phase draws its random numbers from generators seeded by the run's seed and the phase's
name, and an in-phase checkpoint saves them with the trainer's state, so ``resume=True`` ends
with the same numbers as an uninterrupted run. The first Ctrl-C lets the current step finish,
saves and stops (a second one stops at once, keeping the last checkpoint on disk). The run
folder (:class:`~robustgame.runner.rundir.RunDir`) is held with a lock for the run's life.
"""

from __future__ import annotations

import contextlib
import logging
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import torch
import yaml

from robustgame.errors import ConfigError, CorruptFileError
from robustgame.runner.build import Experiment, check_data_refs
from robustgame.configuration.loader import ExperimentConfig, config_from_dict, load_config
from robustgame.configuration.logger import check_logger_backend
from robustgame.runner.metrics import MetricsWriter, make_logger, rows_from_logs
from robustgame.runner.context import RunContext, RunInterrupted, StopFlag, log
from robustgame.runner.phases.diagnostics import Diagnostics
from robustgame.runner.phases.evaluate import Evaluate
from robustgame.runner.phases.training import Pretrain
from robustgame.runner.preflight import preflight
from robustgame.runner.progress import no_progress
from robustgame.runner.phases.outputs import write_report
from robustgame.runner.rundir import RunDir
from robustgame.runner.schemes import build_schemes, options_for

__all__ = ["run_experiment", "phases_for", "RunInterrupted", "OUTPUT_FILES", "CHECKPOINT", "RESUMABLE"]

#: The files a finished run leaves in its output directory.
OUTPUT_FILES = RunDir.OUTPUT_FILES
CHECKPOINT = RunDir.CHECKPOINT
_FORMAT_VERSION = 3  # 3: what schemes leave for others under "left", and "diagnostics" by scheme


class _SchemePhase:
    """A scheme as a phase of the run: named by its ``phase_name``."""

    def __init__(self, scheme) -> None:
        self.scheme = scheme
        self.name = scheme.phase_name

    def run(self, ctx: RunContext) -> None:
        self.scheme.run(ctx)


def phases_for(cfg: ExperimentConfig) -> list:
    """The phases a configuration runs, in order: pre-training, the schemes by ``stage`` (in
    ``schemes.run`` order within a stage), evaluation, the diagnostics.

    Raises:
        ConfigError: two phases of one name (a finished phase is recognised by its name, so a
            second one of that name would be skipped), or a scheme's ``requires`` unmet.
    """
    schemes = build_schemes(cfg)
    phases = [Pretrain(), *(_SchemePhase(s) for s in schemes), Evaluate(), Diagnostics(schemes)]
    names = [p.name for p in phases]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(f"two phases of this run are called {twice}: a scheme's phase_name must differ from every "
                          f"other scheme's and from {', '.join(p.name for p in phases if not isinstance(p, _SchemePhase))}")
    return phases


def _new_state(cfg: ExperimentConfig) -> dict[str, Any]:
    return {"version": _FORMAT_VERSION, "config": yaml.safe_dump(cfg.to_dict()), "done": [], "models": {},
            "left": {}, "logs": {}, "timing": {}, "current": None, "evaluation": None, "diagnostics": None}


@contextmanager
def _file_log(path: Path) -> Iterator[None]:
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    old = log.level
    log.setLevel(logging.INFO)
    try:
        yield
    finally:
        log.removeHandler(handler)
        handler.close()
        log.setLevel(old)


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else k)
        return out
    return [] if a == b else [f"{prefix}: {b!r} (saved) vs {a!r} (given)"]


#: The driver's settings a resumed run may change, with the phase they affect (``None``: nothing
#: that is saved). A scheme adds its own (:attr:`~robustgame.schemes.SchemeBase.resumable`, keys
#: of its section), which affect its phase. A change is refused once the affected phase is done:
#: everything else would make the finished phases disagree with the configuration.
RESUMABLE: dict[str, str | None] = {
    "equilibrium.enabled": "diagnostics", "equilibrium.n_samples": "diagnostics",
    "equilibrium.options": "diagnostics", "checkpoint.every_s": None, "threads": None, "evaluation.batch_size": None,
    "evaluation.n_trajectories": None, "evaluation.figure_conditions": None,
}


def resumable_settings(cfg: ExperimentConfig) -> dict[str, list]:
    """Every setting a resumed run of ``cfg`` may change -> the schemes whose phase it affects
    (``[]``: only the driver's phase in :data:`RESUMABLE`, or nothing saved)."""
    out: dict[str, list] = {k: [] for k in RESUMABLE}
    for s in build_schemes(cfg):
        for key in s.resumable:
            out.setdefault(f"{s.section or s.name}.{key}", []).append(s)
    return out


def _changed_paths(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict) and not prefix.endswith("options"):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _changed_paths(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else k)
        return out
    return [] if a == b else [prefix]


def _resume_overrides(saved: ExperimentConfig, overrides: list[str], state: dict[str, Any]
                      ) -> tuple[ExperimentConfig, list[str]]:
    """Apply overrides to a saved run's configuration, allowing only resumable settings whose
    phase has not finished (e.g. more or fewer game iterations for an unfinished game)."""
    from robustgame.configuration.loader import apply_overrides

    new = config_from_dict(apply_overrides(saved.to_dict(), overrides))
    old_d, new_d = saved.to_dict(), new.to_dict()
    changed = _changed_paths(new_d, old_d)
    allowed = resumable_settings(saved)
    bad = [k for k in changed if k not in allowed]
    if bad:
        raise ConfigError(f"a resumed run cannot change {', '.join(bad)} (finished phases depend on it); resumable "
                          f"settings: {', '.join(allowed)}. Start a new run with --out elsewhere instead")

    def done_phase(key: str) -> str | None:
        phases = [s.phase_name for s in allowed[key]] + ([RESUMABLE[key]] if RESUMABLE.get(key) else [])
        return next((p for p in phases if p in state["done"]), None)

    late = [k for k in changed if done_phase(k) is not None]
    if late:
        raise ConfigError(f"cannot change {', '.join(late)} on resume: phase {done_phase(late[0])!r} is already done")
    cur = state.get("current")
    for scheme in {id(s): s for k in changed for s in allowed[k]}.values():
        section = scheme.section or scheme.name
        scheme.check_resume(options_for(saved, section), options_for(new, section), cur)
        # a trainer's total: the phase running now must not have taken more steps than it allows
        limit = getattr(options_for(new, section), "iterations", None)
        if (cur is not None and cur["phase"] == scheme.phase_name and limit is not None
                and int(cur["trainer"]["iteration"]) > limit):
            raise ConfigError(f"phase {cur['phase']!r} already ran {int(cur['trainer']['iteration'])} steps, more "
                              f"than {section}.iterations={limit}; resume with at least that many")

    def get(d, path):
        for part in path.split("."):
            d = d[part]
        return d

    return new, [f"{k}: {get(old_d, k)!r} -> {get(new_d, k)!r}" for k in changed]


def _check_state_phases(rd: RunDir, state: dict[str, Any], names: list[str]) -> None:
    """A checkpoint to continue names only phases of this run (its done ones, and the one it
    stopped in): else it was written for another run or edited, and continuing would silently
    redo or skip work.

    Raises:
        CorruptFileError: naming the unknown phases and the run's own.
    """
    cur = state.get("current")
    named = list(state.get("done") or []) + ([cur.get("phase")] if isinstance(cur, dict) else [])
    unknown = [n for n in named if n not in names]
    if unknown or not isinstance(state.get("done"), list) or (cur is not None and not isinstance(cur, dict)):
        raise CorruptFileError(f"corrupt checkpoint: {rd.checkpoint_path}: it names phases {unknown or named} that this "
                               f"run does not have (its phases: {names}); start a new run with another --out")


def _execute(ctx: RunContext, phases: list) -> None:
    for phase in phases:
        if phase.name in ctx.state["done"]:
            continue
        phase.run(ctx)
        ctx.finish(phase.name)


def run_experiment(
    config: ExperimentConfig | str | Path | None,
    out_dir: str | Path,
    *,
    overrides: tuple[str, ...] | list[str] = (),
    resume: bool = False,
    progress: bool = True,
    stop_after: tuple[str, int] | None = None,
    force: bool = False,
) -> dict[str, Any]:
    """Run (or, with ``resume``, continue) an experiment and write its outputs in ``out_dir``.

    Args:
        config: an :class:`ExperimentConfig` or a YAML path; with ``resume`` it may be ``None``
            (the run's saved ``config.yaml`` is used) and otherwise must equal the saved one.
        out_dir: the output directory (see :data:`OUTPUT_FILES`); a new run refuses a folder
            that holds a run, or other files (unless ``force``: then nothing there is overwritten).
        overrides: ``key.sub=value`` strings applied to a YAML ``config``; with ``resume`` and
            no ``config``, changes to the saved configuration, limited to :data:`RESUMABLE`
            settings whose phase is not done (e.g. ``game.iterations=300`` to end an unfinished
            game sooner or later).
        resume: continue from ``out_dir``'s checkpoint.
        progress: show progress bars (𝒥 and gradient norms in the game's bar).
        stop_after: ``(phase, step)`` — behave as if Ctrl-C were pressed after that step
            (``step=-1``: at the end of the phase); for tests of resume.
        force: start a new run in a non-empty folder that holds no run.

    Returns:
        the contents of ``results.json``.

    Raises:
        RunInterrupted: on Ctrl-C or ``stop_after``, after the checkpoint is saved.
        ConfigError: an invalid configuration, or ``out_dir`` holding another run.
        RunLockedError: another live process holds ``out_dir``.
    """
    rd = RunDir(out_dir)
    out = rd.path
    resume_overrides: list[str] = []
    if isinstance(config, (str, Path)):
        config = load_config(config, list(overrides))
    elif overrides:
        if not (resume and config is None):
            raise ConfigError("overrides apply to a configuration file (or, with resume, to the saved one); apply "
                              "them to the ExperimentConfig instead")
        resume_overrides = list(overrides)
    if config is not None:  # before the folder is claimed: a missing logger package leaves no folder behind
        check_logger_backend(config.logger)
    with rd.claim():
        changes: list[str] = []
        state: dict[str, Any] | None = None
        rd.remove_temporaries()  # an interrupted atomic write's leftovers: nobody else holds the folder
        if resume and rd.started_before_checkpoint():
            # killed before its first checkpoint: nothing to continue, so start again from scratch
            # with the configuration given, or the one it saved (config.yaml comes before any phase)
            if config is None and rd.config_path.is_file():
                config = config_from_dict(rd.read_config())
            if config is None:
                rd.check_resume()  # the named error: nothing to continue, start it again
            resume = False
        if resume:
            data, state = rd.check_resume()  # refuses a config.yaml edited since the checkpoint
            saved = config_from_dict(data)
            if state.get("version") != _FORMAT_VERSION:
                raise ConfigError(f"{rd.checkpoint_path} was written by another version of the runner (format "
                                  f"{state.get('version')}, this one reads {_FORMAT_VERSION}); start a new run")
            if config is not None and config.to_dict() != saved.to_dict():
                diffs = _diff(config.to_dict(), saved.to_dict())
                raise ConfigError(f"the configuration differs from the one {out} was started with: "
                                  f"{'; '.join(diffs[:8])}. Resume without CONFIG (or with the same one and "
                                  f"overrides), or use a new --out")
            config = saved
            if resume_overrides:
                config, changes = _resume_overrides(saved, resume_overrides, state)
                config.origin = {"resume_overrides": resume_overrides}  # for overrides.yaml
        else:
            if config is None:
                raise ConfigError("a configuration is needed to start a run (only --resume can do without one)")
            rd.check_new(force=force)
            rd.mark_started()
        check_logger_backend(config.logger)  # a resumed run's saved configuration
        check_data_refs(config)
        preflight(config)  # every component built on stand-in data: a bad argument fails in well under a second
        with contextlib.nullcontext() if progress else no_progress():  # the datasets' bars too
            return _run(rd, config, state, changes, progress, stop_after)


def _run(rd: RunDir, config: ExperimentConfig, state: dict[str, Any] | None, changes: list[str], progress: bool,
         stop_after: tuple[str, int] | None) -> dict[str, Any]:
    out = rd.path
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    phases = phases_for(config)
    if state is not None:
        _check_state_phases(rd, state, [p.name for p in phases])
    with _file_log(rd.log_path):
        if state is not None:
            log.info("resuming %s (done: %s)", out, ", ".join(state["done"]) or "nothing")
            if changes:  # the checkpoint first: check_resume compares config.yaml with it
                state["config"] = yaml.safe_dump(config.to_dict())
                rd.save_checkpoint(state)
                rd.write_config(config.to_dict())
                rd.write_overrides(resumed=config.origin.get("resume_overrides", []))
                log.info("resumed with changed settings: %s", "; ".join(changes))
        else:
            state = _new_state(config)
            log.info("starting %s in %s", config.name, out)
        t0 = time.perf_counter()
        exp = Experiment.build(config)  # every component built and every split loaded before config.yaml is written
        state["timing"]["data"] = state["timing"].get("data", 0.0) if state["done"] else time.perf_counter() - t0
        if not rd.config_path.is_file():
            rd.write_config(config.to_dict())  # resolved: the components' defaults are filled in by the loader
            rd.write_overrides(config.origin)
        metrics = MetricsWriter(rd.metrics_path, make_logger(config.logger, out, config.name))
        # metrics.csv again from the checkpoint: a resumed phase repeats no logged step
        logs, logged = dict(state["logs"]), [p.name for p in phases if p.name in state["done"]]
        cur = state.get("current")
        if cur is not None:
            logs[cur["phase"]] = cur["trainer"].get("log", {})
            logged.append(cur["phase"])
        metrics.reset(rows_from_logs(logs, logged))
        metrics.log_config(config.to_dict())
        flag = StopFlag()
        ctx = RunContext(exp, state, out, lambda: rd.save_checkpoint(state), metrics, progress, stop_after, flag)
        with flag.installed():
            try:
                _execute(ctx, phases)
            except RunInterrupted as exc:
                log.info("%s", exc)
                raise
            except KeyboardInterrupt:
                log.info("interrupted at once; the last checkpoint in %s is kept", rd.checkpoint_path)
                raise
        results = write_report(rd, exp, state)
        metrics.log_results(results)
        log.info("finished: results in %s", rd.results_path)
    return results
