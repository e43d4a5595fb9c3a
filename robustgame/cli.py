"""The ``robustgame`` command line.

::

    robustgame run CONFIG [key.sub=value ...] --out DIR      run an experiment
    robustgame run --out DIR --resume                         continue an interrupted run
    robustgame run --resume DIR                               (the same)
    robustgame run --out DIR --resume game.iterations=300     resume with a changed game length
    robustgame list [KIND]                                    registered components, per kind
    robustgame show DIR                                       print a finished run's table
    robustgame demo                                           configs/arima_quick.yaml -> runs/arima_quick
    robustgame sweep CONFIG --seeds 0-4 --grid K=V1,V2 --out DIR  seeds x grid as Ray tasks (resumable)

Exit status: 0 on success, 2 for a configuration error (with a suggestion where one applies),
130 when interrupted (a checkpoint is saved; resume with ``--resume``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["main"]

_REPO_CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def _split_config(items: list[str]) -> tuple[str | None, list[str]]:
    """The first item without ``=`` is the configuration file, the rest are overrides."""
    config, overrides = None, []
    for item in items:
        if config is None and "=" not in item:
            config = item
        else:
            overrides.append(item)
    return config, overrides


def _cmd_run(args: argparse.Namespace) -> int:
    from robustgame.runner.experiment import run_experiment
    from robustgame.runner.report import format_table

    items = list(args.items)
    if isinstance(args.resume, str) and "=" in args.resume:  # `--resume key=value`: an override, not a DIR
        items.append(args.resume)
        args.resume = True
    config, overrides = _split_config(items)
    out = args.out
    resume = args.resume is not None
    if isinstance(args.resume, str):
        if out is not None and Path(out) != Path(args.resume):
            print(f"error: --resume {args.resume} and --out {out} name different directories", file=sys.stderr)
            return 2
        out = args.resume
    if out is None:
        print("error: give the output directory with --out DIR", file=sys.stderr)
        return 2
    if config is None and not resume:
        print("error: give a configuration file (e.g. configs/arima_quick.yaml), or --resume an existing run",
              file=sys.stderr)
        return 2
    results = run_experiment(config, out, overrides=overrides, resume=resume, progress=not args.no_progress)
    print(format_table(results), end="")
    print(f"\nwrote {Path(out) / 'results.json'}, table.md, costs.png, trajectories.png, training.png, run.log")
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from robustgame.registry import KINDS, available

    kinds = [args.kind] if args.kind else list(KINDS)
    for kind in kinds:
        names = available(kind)
        print(f"{kind}: {', '.join(names) if names else '(none registered)'}")
    if not args.kind and _REPO_CONFIGS.is_dir():
        print(f"configs: {', '.join(sorted(p.name for p in _REPO_CONFIGS.glob('*.yaml')))}")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from robustgame.runner.report import format_table, load_results

    print(format_table(load_results(args.dir)), end="")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from robustgame.runner.experiment import CHECKPOINT, run_experiment
    from robustgame.runner.report import format_table

    cfg = _REPO_CONFIGS / "arima_quick.yaml"
    out = Path(args.out)
    resume = (out / CHECKPOINT).is_file()
    results = run_experiment(None if resume else cfg, out, resume=resume, progress=not args.no_progress)
    print(format_table(results), end="")
    print(f"\nwrote {out / 'results.json'}, table.md, costs.png, trajectories.png, training.png, run.log")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    # the sweep lives in robustgame.runner.sweep (Ray is imported there, only when runs start)
    from robustgame.runner.sweep import load_plan, plan_sweep, run_sweep

    config, overrides = _split_config(args.items)
    if config is None:
        if args.grid or args.seeds or overrides or args.set:
            print("error: --seeds, --grid and overrides need a configuration file; without one, the sweep in "
                  "--out continues as it was started", file=sys.stderr)
            return 2
        plan = load_plan(args.out)
    else:
        plan = plan_sweep(config, args.seeds or "0-4", args.grid, args.out, overrides + list(args.set))
    try:
        summary = run_sweep(plan, address=args.address, num_cpus=args.num_cpus, cpus_per_task=args.cpus_per_task,
                            max_concurrent=args.max_concurrent, send_files=args.send_files, alpha=args.alpha)
    except KeyboardInterrupt:
        print(f"\ninterrupted; finished runs and checkpoints are kept: continue with robustgame sweep --out {args.out}",
              file=sys.stderr)
        return 130
    return 0 if summary["n_failed"] == 0 and summary["n_missing"] == 0 else 1


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="robustgame", description="Robust forecasting games: run and inspect experiments.")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run an experiment from a configuration file")
    r.add_argument("items", nargs="*", metavar="CONFIG [key.sub=value ...]",
                   help="a YAML configuration file, then overrides such as game.iterations=100")
    r.add_argument("--out", help="output directory (results.json, table.md, figures, log, checkpoints)")
    r.add_argument("--resume", nargs="?", const=True, default=None, metavar="DIR",
                   help="continue the interrupted run in --out (or in DIR)")
    r.add_argument("--no-progress", action="store_true", help="no progress bars")
    r.set_defaults(func=_cmd_run)

    ls = sub.add_parser("list", help="list registered components")
    ls.add_argument("kind", nargs="?", help="only this kind (dataset, forecaster, adversary, controller, solver)")
    ls.set_defaults(func=_cmd_list)

    sh = sub.add_parser("show", help="print the table of a finished run")
    sh.add_argument("dir", help="the --out directory of a run")
    sh.set_defaults(func=_cmd_show)

    d = sub.add_parser("demo", help="run configs/arima_quick.yaml into runs/arima_quick")
    d.add_argument("--out", default="runs/arima_quick")
    d.add_argument("--no-progress", action="store_true")
    d.set_defaults(func=_cmd_demo)

    sw = sub.add_parser("sweep", help="run a configuration over seeds x a grid of values, as Ray tasks (needs ray)")
    sw.add_argument("items", nargs="*", metavar="CONFIG [key.sub=value ...]",
                    help="a YAML configuration file, then overrides applied to every run (none: continue "
                         "the sweep in --out as it was started)")
    sw.add_argument("--seeds", default=None, help="seeds, e.g. 0-9 or 0,3,7 (default 0-4)")
    sw.add_argument("--grid", nargs="+", action="extend", default=[], metavar="KEY=V1,V2",
                    help="swept values, e.g. game.lambda_f=1,2,5 game.lambda_a=1,2,5 (the product is run)")
    sw.add_argument("--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                    help="more overrides for every run (may come after --grid)")
    sw.add_argument("--out", required=True, help="sweep directory: runs/<point>/seed<k>, summary.json/.md, "
                                                 "sensitivity.png; the same DIR again resumes")
    sw.add_argument("--address", default=None, help="Ray cluster address (default: start Ray on this machine)")
    sw.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray instance (default: all)")
    sw.add_argument("--cpus-per-task", type=float, default=1, help="CPUs (and torch threads) per run (default 1)")
    sw.add_argument("--max-concurrent", type=int, default=None, help="at most this many runs at once")
    sw.add_argument("--send-files", action="store_true",
                    help="workers do not share --out's file system: runs write on the worker and send files back")
    sw.add_argument("--alpha", type=float, default=0.05, help="significance level of the summary (default 0.05)")
    sw.set_defaults(func=_cmd_sweep)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``robustgame`` script; returns the exit status."""
    from robustgame.errors import ConfigError, UnknownComponentError
    from robustgame.runner.experiment import RunInterrupted

    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, UnknownComponentError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except RunInterrupted as exc:
        print(f"\n{exc}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("\ninterrupted; the last checkpoint on disk is kept (resume with --resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
