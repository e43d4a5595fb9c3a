"""Sweeps over seeds and configuration values: one runner call per grid point × seed, on Ray.

::

    plan = plan_sweep("configs/arima_quick.yaml", seeds=range(5),
                      grid={"game.lambda_f": [1, 2, 5], "game.lambda_a": [1, 2, 5]}, out="runs/sens")
    summary = run_sweep(plan, max_concurrent=2)

Every run is :func:`~robustgame.runner.run_experiment` in its own folder
``DIR/runs/<point>/seed<k>``, executed as a Ray task. Ray runs on this machine when no address
is given (a private local instance, no set-up beyond ``pip install ray``) and on a cluster when
given one; the number of runs in flight follows the CPUs Ray sees divided by ``cpus_per_task``
(and the GPUs divided by ``gpus_per_task`` for runs on a CUDA device), and ``max_concurrent``
caps it.

Resuming: a sweep started again with the same ``DIR`` skips the runs that have finished
(``results.json`` present, complete, and written for the same configuration), continues the
ones that left a checkpoint, and starts the rest (including the ones that failed before).
A run that fails has its traceback written to ``error.txt`` in its folder and does not stop
the others. When every run has been tried, :mod:`robustgame.sweeps.summary` writes
``DIR/summary.json``, ``DIR/summary.md`` and ``DIR/sensitivity.png``, and
:mod:`robustgame.sweeps.table` every finished run's numbers to ``DIR/runs.csv``.

Ray is imported only inside :func:`run_sweep`, so nothing else in the package needs it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence


from robustgame.atomic_io import atomic_path, atomic_write_text
from robustgame.errors import ConfigError
from robustgame.sweeps import summary as sweep_summary, table as sweep_table
from robustgame.configuration.loader import config_from_dict, dump_config
from robustgame.runner.rundir import RunDir
from robustgame.sweeps.plan import (  # noqa: F401 - the plan's API, re-exported
    GROUP_FILE, PLAN_FILE as _PLAN_FILE, SweepPlan, SweepRun, _clear, is_finished, load_plan, load_plans, parse_grid,
    parse_seeds, plan_sweep, plan_sweeps, run_state,
)

__all__ = [
    "SweepRun",
    "SweepPlan",
    "parse_seeds",
    "parse_grid",
    "plan_sweep",
    "plan_sweeps",
    "load_plan",
    "load_plans",
    "run_state",
    "is_finished",
    "execute_run",
    "run_sweep",
    "run_sweeps",
    "gpus_per_run",
    "ERROR_FILE",
]

log = logging.getLogger("robustgame.sweep")

#: The file a failed run leaves in its folder: the exception and its traceback.
ERROR_FILE = RunDir.ERROR


# -- one run (what a Ray task executes) -------------------------------------------------------
def execute_run(config: Mapping[str, Any], out_dir: str, resume: bool, threads: int | None = 1,
                send_files: bool = False) -> dict[str, Any]:
    """Run one configuration into ``out_dir`` and report how it went; never raises.

    Args:
        config: plain configuration data (validated again here, on the worker).
        out_dir: the run's folder; with ``send_files`` the run goes to a temporary folder on
            the worker instead, and its files (except checkpoints) come back in the result.
        resume: continue the checkpoint in ``out_dir``. The folder is looked at again here, so a
            task that Ray retries after its worker died continues the checkpoint that the first
            attempt left, whatever ``resume`` says.
        threads: ``torch.set_num_threads`` for the run (one run per CPU Ray hands out).

    Returns:
        ``{"status": "finished" | "failed" | "interrupted", "error": str | None,
        "traceback": str | None, "wall_s": float, "files": {relative path: bytes} | None}``.
    """
    t0 = time.perf_counter()
    out: dict[str, Any] = {"status": "failed", "error": None, "traceback": None, "wall_s": 0.0, "files": None}
    tmp = None
    try:
        import torch

        from robustgame.runner.experiment import RunInterrupted, run_experiment

        if threads:
            torch.set_num_threads(int(threads))
        target = Path(out_dir)
        if send_files:
            tmp = Path(tempfile.mkdtemp(prefix="robustgame-sweep-"))
            target = tmp / "run"
        cfg = config_from_dict(config)
        if not send_files:
            rd = RunDir(target)
            if rd.state(config) == "finished":
                out["status"] = "finished"
                return out
            resume = rd.resumable(config)  # a failed attempt's checkpoint is continued too
            if not resume:
                _clear(target)
            (target / ERROR_FILE).unlink(missing_ok=True)  # this attempt writes its own
        try:
            run_experiment(None if resume else cfg, target, resume=resume, progress=False)
            out["status"] = "finished"
        except RunInterrupted as exc:  # ray.cancel() or Ctrl-C: the checkpoint is on disk
            out.update(status="interrupted", error=str(exc))
        if send_files and out["status"] == "finished":
            out["files"] = {str(p.relative_to(target)): p.read_bytes() for p in sorted(target.rglob("*"))
                            if p.is_file() and p.relative_to(target).parts[0] != "checkpoints"}
    except KeyboardInterrupt:
        out.update(status="interrupted", error="interrupted")
    except Exception as exc:  # a failed run is recorded, the sweep goes on
        out.update(status="failed", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        out["wall_s"] = time.perf_counter() - t0
    return out


def _write_files(out: Path, files: Mapping[str, bytes]) -> None:
    for rel, data in files.items():
        path = out / rel
        if ".." in Path(rel).parts or Path(rel).is_absolute():
            raise ConfigError(f"a worker sent the file name {rel!r}, which points outside {out}")
        with atomic_path(path) as tmp:
            tmp.write_bytes(data)


# -- GPUs --------------------------------------------------------------------------------------
def _cuda_index(device: Any) -> int | None:
    """``None`` for a device that is not CUDA, else its index (0 for plain ``cuda``)."""
    text = str(device or "cpu").strip().lower()
    if not text.startswith("cuda"):
        return None
    _, _, idx = text.partition(":")
    return int(idx) if idx.isdigit() else 0


def gpus_per_run(config: Mapping[str, Any], gpus_per_task: float | None = None) -> float:
    """The GPUs a run's Ray task asks for: ``gpus_per_task`` if given, else 1 for a
    configuration whose ``device`` is CUDA and 0 otherwise.

    Ray shows a task only the GPUs it asked for (``CUDA_VISIBLE_DEVICES``), numbered from 0.

    Raises:
        ConfigError: a negative count; a CUDA run that would get no GPU (``gpus_per_task`` 0),
            or a device index (``cuda:1``) beyond the GPUs the task gets.
    """
    if gpus_per_task is not None and (isinstance(gpus_per_task, bool) or not isinstance(gpus_per_task, (int, float))
                                      or not gpus_per_task >= 0):
        raise ConfigError(f"--gpus-per-task must be a number >= 0, got {gpus_per_task!r}")
    idx = _cuda_index(config.get("device"))
    if idx is None:
        return float(gpus_per_task or 0)
    gpus = 1.0 if gpus_per_task is None else float(gpus_per_task)
    if gpus == 0:
        raise ConfigError(f"device {config.get('device')!r} with --gpus-per-task 0: Ray hides every GPU from a task "
                          f"that asks for none, so the run would find no CUDA device; ask for one (the default) or "
                          f"set device=cpu")
    if idx >= max(1, int(gpus)):
        raise ConfigError(f"device {config.get('device')!r}: each Ray task sees only the {max(1, int(gpus))} GPU(s) "
                          f"it asked for, numbered from 0; write device=cuda (Ray picks the GPU) or ask for more "
                          f"with --gpus-per-task")
    return gpus


def _check_gpus(ray, need: float) -> None:
    """Refuse to start when a run asks for more GPUs than Ray's cluster has (before any run)."""
    if need <= 0:
        return
    have = float((ray.cluster_resources() or {}).get("GPU", 0))
    if have < need:
        raise ConfigError(f"the configuration's device is CUDA and each run asks for {need:g} GPU(s), but Ray sees "
                          + (f"only {have:g}" if have else "no GPU") + " (on this machine, or in the cluster of "
                          "--address); run where a GPU is visible, or set device=cpu (a CPU sweep asks for none)")


# -- the sweep ---------------------------------------------------------------------------------
def _init_ray(address: str | None, num_cpus: int | None) -> bool:
    """Start (or connect to) Ray; returns whether this call started it (and so shuts it down)."""
    import ray

    if ray.is_initialized():
        return False
    # workers must not print their logs into the sweep's terminal: each run has its run.log
    if address:
        # an existing cluster: its CPUs and its dashboard are the cluster's own settings
        ray.init(address=address, log_to_driver=False)
    else:
        # "local" starts a private instance even if a `ray start` cluster runs on this machine
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False,
                 log_to_driver=False, configure_logging=False)
    return True


def run_sweep(
    plan: SweepPlan,
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    cpus_per_task: float = 1,
    max_concurrent: int | None = None,
    send_files: bool = False,
    alpha: float = 0.05,
    echo: Callable[[str], None] | None = print,
    gpus_per_task: float | None = None,
) -> dict[str, Any]:
    """Run every unfinished run of ``plan`` as a Ray task, then write the summary.

    Args:
        plan: from :func:`plan_sweep`.
        address: a Ray cluster (``"auto"``, ``"ray://head:10001"``, ``"head:6379"``); ``None``
            starts Ray on this machine (or uses the one this process already started).
        num_cpus: CPUs of the local instance (default: all); ignored with ``address``.
        cpus_per_task: CPUs Ray reserves per run (torch uses as many threads).
        max_concurrent: at most this many runs in flight (default: as many as the CPUs allow).
        send_files: the workers do not see ``plan.out`` (no shared file system): each run goes
            to a temporary folder on its worker and its files come back to this machine
            (an interrupted run then restarts from scratch instead of from its checkpoint).
        alpha: significance level of the summary.
        echo: where progress lines go (``None``: nowhere).
        gpus_per_task: GPUs Ray reserves per run (see :func:`gpus_per_run`; default: 1 for a
            run whose ``device`` is CUDA, else 0). A CUDA sweep where Ray sees too few GPUs
            is refused before any run starts.

    Returns:
        the summary (also written to ``summary.json``, ``summary.md`` and ``sensitivity.png``;
        the runs' numbers to ``runs.csv``).
    """
    return run_sweeps([plan], address=address, num_cpus=num_cpus, cpus_per_task=cpus_per_task,
                      max_concurrent=max_concurrent, send_files=send_files, alpha=alpha, echo=echo,
                      gpus_per_task=gpus_per_task)[0]


def run_sweeps(
    plans: Sequence[SweepPlan],
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    cpus_per_task: float = 1,
    max_concurrent: int | None = None,
    send_files: bool = False,
    alpha: float = 0.05,
    echo: Callable[[str], None] | None = print,
    gpus_per_task: float | None = None,
) -> list[dict[str, Any]]:
    """Several sweeps (for example, one per experiment) in one pool of Ray workers.

    Each plan keeps its own directory, ``sweep.yaml`` and summary, exactly as :func:`run_sweep`
    would write them, but their runs share the workers: run one after the other, the last
    runs of each sweep leave CPUs idle while they finish (five runs on two CPUs take three
    rounds). Runs start in the order given, the plans' first to last, so put the plan with the
    longest runs first: the short runs then fill the CPUs while the long ones finish.

    Args are those of :func:`run_sweep`; the plans' directories must differ.

    Returns:
        one summary per plan, in the plans' order.
    """
    say = echo or (lambda _msg: None)
    if cpus_per_task <= 0:
        raise ConfigError(f"cpus_per_task must be positive, got {cpus_per_task}")
    if num_cpus is not None and (isinstance(num_cpus, bool) or not isinstance(num_cpus, int) or num_cpus < 1):
        raise ConfigError(f"num_cpus (the CPUs Ray may use) must be a positive integer, got {num_cpus!r}")
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not 0.0 < alpha < 1.0:
        raise ConfigError(f"alpha (the significance level of the per-seed tests) must be in (0, 1), e.g. 0.05; got "
                          f"{alpha!r}")
    if max_concurrent is not None and max_concurrent < 1:
        raise ConfigError(f"max_concurrent must be at least 1, got {max_concurrent}")
    if not plans:
        raise ConfigError("no sweep to run: give at least one plan")
    outs = [Path(p.out).absolute() for p in plans]
    if len(set(outs)) != len(outs):
        raise ConfigError(f"two sweeps write to the same directory ({sorted(map(str, outs))}); give each its own")
    gpus = {str(r.out_dir): gpus_per_run(r.config, gpus_per_task) for p in plans for r in p.runs}  # errors first
    t_start = time.perf_counter()
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    with contextlib.ExitStack() as stack:
        for plan in plans:  # one sweep at a time in a DIR
            stack.enter_context(RunDir(plan.out).claim())
        return _run_sweeps(list(plans), address, num_cpus, cpus_per_task, max_concurrent, send_files, alpha, say,
                           t_start, started, gpus)


def _todo(plan: SweepPlan, send_files: bool, say: Callable[[str], None]) -> list[tuple[SweepRun, bool]]:
    """The plan's runs that still have to run, each with whether it continues a checkpoint."""
    atomic_write_text(plan.out / _PLAN_FILE, dump_config(plan.to_dict()))
    todo: list[tuple[SweepRun, bool]] = []
    n_done = 0
    for run in plan.runs:
        rd = RunDir(run.out_dir)
        state = rd.state(run.config)
        if state == "finished":
            n_done += 1
        elif state in ("resumable", "failed") and not send_files and rd.resumable(run.config):
            todo.append((run, True))
        else:
            _clear(run.out_dir)
            todo.append((run, False))
    say(f"sweep {plan.out}: {len(plan.runs)} runs ({len(plan.points)} {'points' if plan.sample else 'grid points'} "
        f"x {len(plan.seeds)} seeds); "
        f"{n_done} finished before, {len(todo)} to run"
        + (f" ({sum(r for _, r in todo)} from their checkpoints)" if any(r for _, r in todo) else ""))
    return todo


def _run_sweeps(plans, address, num_cpus, cpus_per_task, max_concurrent, send_files, alpha, say, t_start, started,
                gpus=None):
    todos = [_todo(plan, send_files, say) for plan in plans]
    todo = [item for t in todos for item in t]
    outcomes: dict[str, dict[str, Any]] = {}  # by the run's folder (labels repeat across plans)
    if todo:
        try:
            import ray
        except ImportError:
            raise ConfigError('sweeps run on Ray, which is not installed: pip install "ray>=2.9" '
                              '(or the extra, pip install "robustgame[sweep]")') from None

        ray_started = _init_ray(address, num_cpus)  # not `started`: that is the call's start time
        try:
            gpus = gpus or {}
            _check_gpus(ray, max((gpus.get(str(r.out_dir), 0.0) for r, _ in todo), default=0.0))
            outcomes = _dispatch(ray, todo, cpus_per_task, max_concurrent, send_files, say, gpus)
        finally:
            if ray_started:
                ray.shutdown()

    wall = time.perf_counter() - t_start
    shared = [str(p.out) for p in plans] if len(plans) > 1 else None
    summaries, plan_rows = [], []
    for plan, plan_todo in zip(plans, todos):
        mine = {run.label: outcomes[str(run.out_dir)] for run, _ in plan_todo if str(run.out_dir) in outcomes}
        rows = sweep_table.run_rows(plan)  # read once: this sweep's runs.csv and the group's
        plan_rows.append(rows)
        summaries.append(_summarize(plan, mine, wall, started, shared, alpha, say, rows,
                                    max_concurrent=max_concurrent, cpus_per_task=cpus_per_task, address=address,
                                    num_cpus=num_cpus))
    group = Path(plans[0].out).absolute().parent
    if len(plans) > 1 and (group / GROUP_FILE).is_file() and all(Path(p.out).absolute().parent == group
                                                                 for p in plans):  # plan_sweeps' group folder
        atomic_write_text(group / sweep_table.RUNS_CSV,
                          sweep_table.rows_to_csv(*sweep_table.combined_table(plans, plan_rows)))
    return summaries


def _summarize(plan, outcomes, wall, started, shared, alpha, say, rows=None, **call) -> dict[str, Any]:
    """Write the plan's summary, with this call's wall time added to those of earlier calls."""
    summary = sweep_summary.summarize(plan, alpha=alpha)
    summary["this_invocation"] = {"wall_s": wall, "ran": sorted(outcomes),
                                  "statuses": {k: v["status"] for k, v in sorted(outcomes.items())}}
    # the wall time of every call that ran something, kept across restarts (a call that only
    # re-summarises must not erase how long the sweep took)
    previous = _read_json(plan.out / "summary.json")
    calls = list(previous.get("calls") or []) if isinstance(previous, dict) else []
    if outcomes:
        entry = {"started_utc": started, "wall_s": wall, "n_ran": len(outcomes),
                 "n_finished": sum(v["status"] == "finished" for v in outcomes.values()), **call}
        if shared:  # the wall time is that of every sweep in the call together
            entry["shared_with"] = shared
            entry["core_s"] = float(sum(v["wall_s"] for v in outcomes.values()))
        calls.append(entry)
    summary["calls"] = calls
    summary["wall_s_total"] = float(sum(c["wall_s"] for c in calls))
    sweep_summary.write_summary(summary, plan.out)
    sweep_table.write_runs_csv(plan, rows=rows)
    say(f"sweep {plan.out}: {summary['n_finished']}/{summary['n_runs']} runs finished, {summary['n_failed']} failed; "
        f"{wall:.0f} s. Wrote summary.json, summary.md, runs.csv" + (", sensitivity.png" if summary.get("figure") else ""))
    return summary


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _dispatch(ray, todo, cpus_per_task, max_concurrent, send_files, say, gpus=None) -> dict[str, dict[str, Any]]:
    """Submit the runs (at most ``max_concurrent`` in flight) and record each as it ends;
    ``gpus``: the GPUs each run's task asks for, by its folder (none if absent)."""
    threads = max(1, int(cpus_per_task))
    gpus = gpus or {}
    task = ray.remote(num_cpus=cpus_per_task, max_retries=1)(execute_run)
    pending = list(todo)
    in_flight: dict[Any, SweepRun] = {}
    outcomes: dict[str, dict[str, Any]] = {}
    cap = max_concurrent or len(pending)
    total = len(pending)
    try:
        while pending or in_flight:
            while pending and len(in_flight) < cap:
                run, resume = pending.pop(0)
                if not send_files:
                    run.out_dir.parent.mkdir(parents=True, exist_ok=True)
                g = gpus.get(str(run.out_dir), 0.0)
                ref = (task.options(num_gpus=g) if g else task).remote(run.config, str(run.out_dir), resume, threads,
                                                                       send_files)
                in_flight[ref] = run
            ready, _ = ray.wait(list(in_flight), num_returns=1)
            for ref in ready:
                run = in_flight.pop(ref)
                try:
                    res = ray.get(ref)
                except Exception as exc:  # the worker died (out of memory, a crashed node...)
                    res = {"status": "failed", "error": f"{type(exc).__name__}: {exc}",
                           "traceback": traceback.format_exc(), "wall_s": float("nan"), "files": None}
                _record(run, res)
                outcomes[str(run.out_dir)] = res
                msg = f"[{len(outcomes)}/{total}] {run.out_dir.parent.parent.parent.name}/{run.label}: " \
                      f"{res['status']} in {res['wall_s']:.0f} s"
                say(msg + (f" ({res['error']})" if res["status"] != "finished" else ""))
    except KeyboardInterrupt:
        say(f"interrupted: stopping {len(in_flight)} runs in flight (each saves a checkpoint); "
            f"start the same sweep again to continue")
        for ref in in_flight:
            ray.cancel(ref)
        ready, _ = ray.wait(list(in_flight), num_returns=len(in_flight), timeout=60)
        for ref in ready:
            try:
                res = ray.get(ref)
            except Exception:
                continue
            _record(in_flight[ref], res)
        raise
    return outcomes


def _record(run: SweepRun, res: dict[str, Any]) -> None:
    if res.get("files"):
        _clear(run.out_dir)
        _write_files(run.out_dir, res["files"])
    if res["status"] == "failed":
        run.out_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run.out_dir / ERROR_FILE, f"{res['error']}\n\n{res.get('traceback') or ''}")
