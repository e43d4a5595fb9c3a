"""The ``robustgame`` command line.

::

    robustgame run CONFIG --out DIR [key.sub=value ...]       run an experiment (overrides anywhere)
    robustgame run --out DIR --resume                         continue an interrupted run
    robustgame run --resume DIR                               (the same)
    robustgame run --out DIR --resume game.iterations=300     resume with a changed game length
    robustgame config CONFIG [key.sub=value ...]              every key: its value and its default
    robustgame list [KIND]                                    registered components and shipped configs
    robustgame show DIR [--condition NAME] [--compact]        print a finished run's table (one condition, narrow),
                                                              or a sweep's summary (DIR of robustgame sweep)
    robustgame demo                                           arima_quick -> runs/arima_quick
    robustgame sweep CONFIG --seeds 0-4 --grid K=V1,V2 --out DIR  seeds x grid as Ray tasks (resumable)
    robustgame sweep CONFIG --sample K=loguniform:0.1,10 --num-samples 8 --out DIR   random search x seeds
    robustgame sweep CONFIG1 CONFIG2 --seeds 0-4 --out DIR       one sweep per file in DIR/<name>, one pool
    robustgame export RUN --scheme robust -o model.pt         one trained forecaster as a self-describing file

CONFIG is a YAML file, or the name of a configuration shipped inside the package
(``robustgame list`` shows them: ``arima_quick``, ``arima``, ``lane_change``), so the commands
work after ``pip install`` outside a checkout.

Exit status: 0 on success; 2 for an error in the input (configuration, files, folders, a
missing optional package), with one message and no traceback (``ROBUSTGAME_DEBUG=1`` shows
it); 130 when interrupted (a checkpoint is saved; resume with ``--resume``).

This module imports nothing heavy at the top: ``robustgame --help`` never loads torch.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

__all__ = ["main", "shipped_configs", "resolve_config"]

#: the configurations shipped inside the package (top-level ``configs/`` links here in a checkout)
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
DEMO_CONFIG = "arima_quick"
_OTHER_OUTPUTS = "table.md, costs.png, differences.png, trajectories.png, training.png, run.log"  # beside results.json


class _UsageError(Exception):
    """A mistake on the command line that argparse cannot see (exit status 2)."""


def shipped_configs() -> dict[str, Path]:
    """Name (file stem) -> path of every configuration shipped inside the package."""
    from robustgame.configuration.loader import shipped_configs

    return shipped_configs()


def resolve_config(item: str) -> str:
    """``item`` if it is an existing file, else the shipped configuration of that name
    (``arima_quick`` or ``arima_quick.yaml``); unchanged otherwise (the loader names the error).
    :func:`robustgame.load_config` takes the same names."""
    from robustgame.configuration.loader import resolve_config

    return resolve_config(item)


def _split_config(items: list[str]) -> tuple[str | None, list[str]]:
    """The first item without ``=`` is the configuration file, the rest are overrides."""
    config, overrides = None, []
    for item in items:
        if config is None and "=" not in item:
            config = item
        elif "=" not in item:
            raise _UsageError(f"{item!r} is neither an override (key.sub=value) nor the configuration, which "
                              f"was already given as {config!r}")
        else:
            overrides.append(item)
    return (resolve_config(config) if config is not None else None), overrides


def _progress(args: argparse.Namespace) -> bool:
    if getattr(args, "no_progress", False):
        from robustgame._progress import set_progress

        set_progress(False)  # the datasets' and every other bar, not only the runner's
        return False
    return True


# -- commands -----------------------------------------------------------------------------
def _cmd_run(args: argparse.Namespace) -> int:
    items = list(args.items)
    if isinstance(args.resume, str) and "=" in args.resume:  # `--resume key=value`: an override, not a DIR
        items.append(args.resume)
        args.resume = True
    config, overrides = _split_config(items)
    out = args.out
    resume = args.resume is not None
    if isinstance(args.resume, str):
        if out is not None and Path(out) != Path(args.resume):
            raise _UsageError(f"--resume {args.resume} and --out {out} name different directories")
        out = args.resume
    if out is None:
        raise _UsageError("give the output directory with --out DIR")
    if config is None and not resume:
        raise _UsageError("give a configuration (a YAML file, or a shipped name such as arima_quick; see "
                          "robustgame list), or --resume an existing run")
    progress = _progress(args)
    from robustgame.runner.experiment import run_experiment
    from robustgame.results.report import format_table

    results = run_experiment(config, out, overrides=overrides, resume=resume, progress=progress)
    print(format_table(results), end="")
    print(f"\nwrote {Path(out) / 'results.json'}, {_OTHER_OUTPUTS}")
    return 0


def _cmd_config(args: argparse.Namespace) -> int:
    from robustgame.configuration.view import describe_config

    config, overrides = _split_config(list(args.items))
    if config is None:
        raise _UsageError("give a configuration (a YAML file, or a shipped name such as arima_quick)")
    print(describe_config(config, overrides, only_changed=args.changed), end="")
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from robustgame.registry import KINDS, available

    kinds = [args.kind] if args.kind else list(KINDS)
    for kind in kinds:
        names = available(kind)
        print(f"{kind}: {', '.join(names) if names else '(none registered)'}")
    if not args.kind:
        print(f"configs: {', '.join(shipped_configs()) or '(none shipped)'}  (in {CONFIG_DIR})")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from robustgame.analysis import load_results
    from robustgame.analysis.sweep_results import is_sweep_dir, show_sweep
    from robustgame.analysis.tables import format_compact, select_conditions
    from robustgame.results.report import format_table

    if is_sweep_dir(args.dir):
        print(show_sweep(args.dir, conditions=args.condition, compact=args.compact), end="")
        return 0
    results = load_results(args.dir)
    if args.condition:
        results = select_conditions(results, args.condition)
    print((format_compact if args.compact else format_table)(results), end="")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    cfg = shipped_configs().get(DEMO_CONFIG)
    if cfg is None:
        raise _UsageError(f"the package ships no {DEMO_CONFIG}.yaml in {CONFIG_DIR}: the installation is "
                          f"incomplete; reinstall robustgame")
    progress = _progress(args)
    from robustgame.runner.experiment import CHECKPOINT, run_experiment
    from robustgame.results.report import format_table

    out = Path(args.out)
    resume = (out / CHECKPOINT).is_file()
    results = run_experiment(None if resume else cfg, out, resume=resume, progress=progress)
    print(format_table(results), end="")
    print(f"\nwrote {out / 'results.json'}, {_OTHER_OUTPUTS}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    # the sweep lives in robustgame.sweeps.run (Ray is imported there, only when runs start)
    from robustgame.sweeps.run import load_plans, plan_sweeps, run_sweeps

    configs, overrides = [], []
    for item in args.items:  # every item without "=" is a configuration, the rest are overrides
        (overrides if "=" in item else configs).append(item)
    if not configs:
        if args.grid or args.seeds or overrides or args.set or args.sample or args.num_samples is not None \
                or args.search_seed is not None:
            raise _UsageError("--seeds, --grid, --sample and overrides need a configuration file; without one, the "
                              "sweep in --out continues as it was started")
        plans = load_plans(args.out)
    else:
        plans = plan_sweeps([resolve_config(c) for c in configs], args.seeds or "0-4", args.grid, args.out,
                            overrides + list(args.set), sample=args.sample, num_samples=args.num_samples,
                            search_seed=0 if args.search_seed is None else args.search_seed)
    try:
        summaries = run_sweeps(plans, address=args.address, num_cpus=args.num_cpus,
                               cpus_per_task=args.cpus_per_task, max_concurrent=args.max_concurrent,
                               send_files=args.send_files, alpha=args.alpha, gpus_per_task=args.gpus_per_task)
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished runs and checkpoints are kept: continue with robustgame sweep --out {args.out}",
              file=sys.stderr)
        return 130
    return 0 if all(s["n_failed"] == 0 and s["n_missing"] == 0 for s in summaries) else 1


def _cmd_export(args: argparse.Namespace) -> int:
    from robustgame.analysis import export_forecaster

    path = export_forecaster(args.run, args.scheme, args.output, force=args.force)
    print(f"wrote {path or args.output}")
    return 0


def _cmd_gains(args: argparse.Namespace) -> int:
    from robustgame.analysis.run_gains import format_gains, gains_of_runs

    _progress(args)  # regenerating a split may draw a bar (the lane change's simulator)
    from robustgame.analysis.run_gains import default_split
    from robustgame.analysis.load import load_run

    split = args.split or default_split(load_run(args.runs[0]))
    gains = gains_of_runs(args.runs, split, args.schemes or None, lead=args.lead, recent=args.recent,
                          out_channel=args.out_channel, in_channel=args.in_channel)
    lead = "all forecast steps" if args.lead is None else f"the first {args.lead} forecast steps"
    over = f"mean over {len(args.runs)} runs ± their standard deviation" if len(args.runs) > 1 else "one run"
    print(format_gains(gains, f"history gains on {split!r}: {lead}, recent = last {args.recent} steps ({over})"))
    return 0


# -- the parser ---------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="robustgame", description="Robust forecasting games: run and inspect experiments.",
        epilog="Overrides (key.sub=value) may go anywhere after the command. CONFIG is a YAML file or a "
               "shipped name (robustgame list). Exit status 2: an input error; 130: interrupted.")
    p.add_argument("--version", action="store_true", help="print the version and exit")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    r = sub.add_parser("run", help="run an experiment from a configuration file")
    r.add_argument("items", nargs="*", metavar="CONFIG [key.sub=value ...]",
                   help="a YAML configuration file (or shipped name), then overrides such as game.iterations=100")
    r.add_argument("--out", help="output directory (results.json, table.md, figures, log, checkpoints)")
    r.add_argument("--resume", nargs="?", const=True, default=None, metavar="DIR",
                   help="continue the interrupted run in --out (or in DIR)")
    r.add_argument("--no-progress", action="store_true", help="no progress bars (the datasets' too)")
    r.set_defaults(func=_cmd_run)

    c = sub.add_parser("config", help="print every key of a configuration with its value and default")
    c.add_argument("items", nargs="*", metavar="CONFIG [key.sub=value ...]",
                   help="a YAML configuration file (or shipped name), then overrides")
    c.add_argument("--changed", action="store_true", help="only the keys whose value differs from the default")
    c.set_defaults(func=_cmd_config)

    ls = sub.add_parser("list", help="list registered components and the shipped configurations")
    ls.add_argument("kind", nargs="?", help="only this kind (dataset, forecaster, adversary, controller, solver, ...)")
    ls.set_defaults(func=_cmd_list)

    sh = sub.add_parser("show", help="print the table of a finished run, or the summary of a sweep")
    sh.add_argument("dir", help="the --out directory of a run or of a sweep")
    sh.add_argument("--condition", action="append", default=[], metavar="NAME",
                    help="only this condition (repeat for several; names as in results.json, e.g. ood)")
    sh.add_argument("--compact", action="store_true",
                    help="a narrow table: one row per condition and scheme (rows of at most 120 characters)")
    sh.set_defaults(func=_cmd_show)

    d = sub.add_parser("demo", help=f"run the shipped {DEMO_CONFIG} configuration into runs/{DEMO_CONFIG}")
    d.add_argument("--out", default=f"runs/{DEMO_CONFIG}")
    d.add_argument("--no-progress", action="store_true", help="no progress bars (the datasets' too)")
    d.set_defaults(func=_cmd_demo)

    sw = sub.add_parser("sweep", help="run configurations over seeds x a grid of values, as Ray tasks (needs ray)")
    sw.add_argument("items", nargs="*", metavar="CONFIG [CONFIG ...] [key.sub=value ...]",
                    help="YAML configuration files, then overrides applied to every run (none: continue "
                         "the sweep in --out as it was started). With several configurations, each sweeps "
                         "into --out/<file name> and all share one pool of workers; put the slowest first")
    sw.add_argument("--seeds", default=None, help="seeds, e.g. 0-9 or 0,3,7 (default 0-4)")
    sw.add_argument("--grid", nargs="+", action="extend", default=[], metavar="KEY=V1,V2",
                    help="swept values, e.g. game.lambda_f=1,2,5 game.lambda_a=1,2,5 (the product is run)")
    sw.add_argument("--sample", nargs="+", action="extend", default=[], metavar="KEY=DIST:ARGS",
                    help="random search: KEY=uniform:LOW,HIGH, KEY=loguniform:LOW,HIGH or KEY=choice:V1,V2,... "
                         "(or DIST(ARGS), quoted); --num-samples points are drawn, each run with every seed "
                         "(and every grid point)")
    sw.add_argument("--num-samples", type=int, default=None, help="points drawn from --sample (default 1)")
    sw.add_argument("--search-seed", type=int, default=None,
                    help="seed of the draw (default 0); the points are saved in sweep.yaml, so a resumed sweep "
                         "runs the same ones")
    sw.add_argument("--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                    help="more overrides for every run (may come after --grid or --sample)")
    sw.add_argument("--out", required=True, help="sweep directory: runs/<point>/seed<k>, summary.json/.md, "
                                                 "runs.csv, sensitivity.png; the same DIR again resumes")
    sw.add_argument("--address", default=None, help="Ray cluster address (default: start Ray on this machine)")
    sw.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray instance (default: all)")
    sw.add_argument("--cpus-per-task", type=float, default=1, help="CPUs (and torch threads) per run (default 1)")
    sw.add_argument("--gpus-per-task", type=float, default=None,
                    help="GPUs Ray reserves per run (default: 1 when the configuration's device is cuda, else 0); "
                         "a cuda sweep where Ray sees no GPU stops before any run")
    sw.add_argument("--max-concurrent", type=int, default=None, help="at most this many runs at once")
    sw.add_argument("--send-files", action="store_true",
                    help="workers do not share --out's file system: runs write on the worker and send files back")
    sw.add_argument("--alpha", type=float, default=0.05, help="significance level of the summary (default 0.05)")
    sw.set_defaults(func=_cmd_sweep)

    ex = sub.add_parser("export", help="save one trained forecaster of a run as a self-describing file")
    ex.add_argument("run", metavar="RUN", help="the --out directory of a finished run")
    ex.add_argument("--scheme", default=None, help="which scheme's forecaster (default: the run's first robust "
                                                   "scheme, the one its headline comparison is about)")
    ex.add_argument("-o", "--output", required=True, metavar="FILE", help="where to write it (e.g. model.pt)")
    ex.add_argument("--force", action="store_true", help="replace FILE if it exists (never a file of a run folder)")
    ex.set_defaults(func=_cmd_export)

    g = sub.add_parser("gains", help="how each scheme's forecaster responds to its history (the gains dforecast/dhistory)",
                       description="Per scheme, the mean over a split's examples of the derivative of the forecast "
                                   "(its mean over the first --lead steps) by each history step, summed (total: a "
                                   "level shift), over the last --recent steps, in absolute value (l1: the most a "
                                   "box attack of one unit per step can move it) and in Euclidean norm (l2: how far "
                                   "independent noise of unit std moves it).")
    g.add_argument("runs", nargs="+", metavar="RUN", help="--out directories of finished runs (e.g. one per seed)")
    g.add_argument("--split", default=None, help="a split of the run's dataset or a name of evaluation.extra "
                                                 "(default: the first shifted split the run's conditions read, "
                                                 "e.g. ood)")
    g.add_argument("--schemes", nargs="+", default=[], metavar="NAME", help="only these schemes")
    g.add_argument("--lead", type=int, default=5, help="forecast steps averaged (default 5)")
    g.add_argument("--recent", type=int, default=5, help="newest history steps in 'recent' (default 5)")
    g.add_argument("--out-channel", type=int, default=0, help="forecast channel (default 0)")
    g.add_argument("--in-channel", type=int, default=0, help="history channel (default 0)")
    g.add_argument("--no-progress", action="store_true", help="no progress bars (the datasets')")
    g.set_defaults(func=_cmd_gains)
    return p


def _parse(argv: list[str] | None) -> argparse.Namespace:
    """Parse, letting ``key=value`` overrides stand anywhere (argparse alone takes positionals
    only before the first option of a subcommand)."""
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    if args.version:
        from importlib.metadata import PackageNotFoundError, version

        try:
            print(f"robustgame {version('robustgame')}")
        except PackageNotFoundError:
            print("robustgame (not installed)")
        raise SystemExit(0)
    if args.command is None:
        parser.print_help(sys.stderr)
        parser.exit(2, "\nerror: give a command (run, config, list, show, demo, sweep, export, gains)\n")
    unknown = [e for e in extra if e.startswith("-") or not hasattr(args, "items")]
    if unknown:
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    if extra:
        args.items = list(args.items) + extra
    return args


def _user_error(exc: BaseException) -> str | None:
    """The message for an error in the user's input (exit 2), or ``None`` for a bug (traceback)."""
    from robustgame.errors import RobustGameError

    if isinstance(exc, _UsageError):
        return str(exc)
    if isinstance(exc, RobustGameError):
        return str(exc)
    if isinstance(exc, OSError):
        where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
        return f"{exc.strerror or exc}{where}" if exc.strerror else str(exc)
    if isinstance(exc, UnicodeDecodeError):
        return f"a file is not valid UTF-8 text ({exc.reason} at byte {exc.start})"
    if isinstance(exc, MemoryError):
        return "out of memory: the configuration asks for more than this machine has (check the dataset sizes)"
    if type(exc).__module__.startswith("yaml"):
        return f"not valid YAML: {exc}"
    import json

    if isinstance(exc, json.JSONDecodeError):
        return f"not valid JSON: {exc}"
    return None


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``robustgame`` script; returns the exit status."""
    args = _parse(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt as exc:  # the runner's RunInterrupted (a subclass) says where its checkpoint is
        print(f"\n{exc}" if str(exc) else "\ninterrupted; the last checkpoint on disk is kept (resume with --resume)",
              file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - sorted into input errors (exit 2) and bugs (re-raised)
        msg = _user_error(exc)
        if msg is None or os.environ.get("ROBUSTGAME_DEBUG"):
            raise
        print(f"error: {msg}", file=sys.stderr)
        return 2
    finally:
        if getattr(args, "no_progress", False):  # main() called in-process (tests, notebooks): undo the switch
            from robustgame._progress import set_progress

            set_progress(None)


if __name__ == "__main__":
    sys.exit(main())
