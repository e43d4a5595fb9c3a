"""Leaderboard: several registered combinations on one configuration, over a few seeds.

Runs the full procedure (pre-training, the four schemes, evaluation) for each forecaster x
solver combination and each seed, then writes a table of the Robust scheme's OoD and
Synthetic Adversarial costs, its improvement over Random on OoD, and the wall time::

    .venv/bin/python benchmarks/leaderboard.py                        # every forecaster x solver, seeds 0 1
    .venv/bin/python benchmarks/leaderboard.py --forecasters mlp lstm --solvers alternating_adam \\
        --seeds 0 1 2 --set game.iterations=50

Finished runs are kept under ``--runs`` (default ``runs/leaderboard``) and reused, so an
interrupted leaderboard continues where it stopped. The table goes to
``benchmarks/results/leaderboard.md`` (``--results``).

Each solver runs with the settings in :data:`SOLVER_SETTINGS` (the learning rates the
configuration gives alternating Adam, Adam directions for the other two so the comparison is
about the update rule, not about plain SGD's step size); each forecaster with its registered
defaults (``forecaster={name: NAME}``).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robustgame.registry import available  # noqa: E402
from robustgame.runner import load_config, run_experiment  # noqa: E402
from robustgame.runner.checkpoint import atomic_write_text  # noqa: E402
from robustgame.analysis import load_results  # noqa: E402

#: Solver sections used for each solver name (learning rates as in the shipped configs).
SOLVER_SETTINGS = {
    "alternating_adam": "{name: alternating_adam, lr_min: 1.0e-3, lr_max: 1.0e-3}",
    "simultaneous_gda": "{name: simultaneous_gda, lr_min: 1.0e-3, lr_max: 1.0e-3, optimizer: adam}",
    "follow_the_ridge": "{name: follow_the_ridge, lr_min: 1.0e-3, lr_max: 1.0e-3, optimizer: adam}",
}


def _stat(values: list[float]) -> str:
    a = np.asarray(values, dtype=float)
    if a.size == 1:
        return f"{a[0]:.4g}"
    return f"{a.mean():.4g} ± {a.std(ddof=1):.2g}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(ROOT / "configs" / "arima_quick.yaml"))
    p.add_argument("--forecasters", nargs="+", default=None, help="default: every registered forecaster")
    p.add_argument("--solvers", nargs="+", default=None, help="default: " + ", ".join(SOLVER_SETTINGS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    p.add_argument("--set", nargs="*", default=[], metavar="key.sub=value", help="overrides for every run")
    p.add_argument("--runs", default=str(ROOT / "runs" / "leaderboard"))
    p.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "leaderboard.md"))
    p.add_argument("--no-equilibrium", action="store_true", help="skip the equilibrium check (saves time)")
    args = p.parse_args(argv)

    forecasters = args.forecasters or available("forecaster")
    solvers = args.solvers or list(SOLVER_SETTINGS)
    extra = list(args.set) + (["equilibrium.enabled=false"] if args.no_equilibrium else [])
    rows = []
    t_all = time.perf_counter()
    for f in forecasters:
        for s in solvers:
            per_seed = []
            for seed in args.seeds:
                out = Path(args.runs) / f"{Path(args.config).stem}-{f}-{s}-seed{seed}"
                solver = SOLVER_SETTINGS.get(s, f"{{name: {s}}}")
                overrides = [f"forecaster={{name: {f}}}", f"solver={solver}", f"seed={seed}",
                             f"name={f}+{s}"] + extra
                cfg = load_config(args.config, overrides)
                if (out / "results.json").is_file():
                    res = load_results(out)
                    if res["config"] != json.loads(json.dumps(cfg.to_dict())):
                        raise SystemExit(f"{out} holds a run of another configuration; remove it or pass --runs")
                else:
                    print(f"== {f} x {s}, seed {seed} -> {out}", flush=True)
                    resume = (out / "checkpoints" / "latest.pt").is_file()
                    res = run_experiment(None if resume else cfg, out, resume=resume, progress=False)
                per_seed.append(res)
            rows.append((f, s, per_seed))

    def col(runs, scheme, cond):
        return [r["schemes"][scheme][cond]["mean"] for r in runs]

    lines = [
        f"# Leaderboard: {Path(args.config).name}, seeds {', '.join(map(str, args.seeds))}",
        "",
        "Mean per-sample overall cost of the Robust scheme (lower is better; mean ± std over seeds), its",
        "improvement over the Random scheme on OoD, and the wall time of the whole run (all four schemes).",
        f"Command: `.venv/bin/python benchmarks/leaderboard.py --config {Path(args.config).relative_to(ROOT) if Path(args.config).is_relative_to(ROOT) else args.config}"
        f" --forecasters {' '.join(forecasters)} --solvers {' '.join(solvers)} --seeds {' '.join(map(str, args.seeds))}"
        + (f" --set {' '.join(shlex.quote(o) for o in args.set)}" if args.set else "") + (" --no-equilibrium" if args.no_equilibrium else "") + "`",
        "",
        "| forecaster | solver | Robust OoD | Robust Synthetic Adversarial | Random OoD | Robust vs Random on OoD | "
        "t-test p < 0.05 (seeds) | wall time (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    ranked = sorted(rows, key=lambda r: float(np.mean(col(r[2], "robust", "ood"))))
    for f, s, runs in ranked:
        imp = [r["improvement_pct"].get("random", {}).get("ood", math.nan) for r in runs]
        sig = sum(1 for r in runs if _mean_test_p(r) < 0.05 and
                  r["improvement_pct"].get("random", {}).get("ood", 0.0) > 0)
        wall = [r["timing_s"]["total"] for r in runs]
        random_ood = _stat(col(runs, "random", "ood")) if "random" in runs[0]["schemes"] else "n/a"
        lines.append(f"| {f} | {s} | {_stat(col(runs, 'robust', 'ood'))} | {_stat(col(runs, 'robust', 'adversarial'))} | "
                     f"{random_ood} | {_stat(imp)} % | {sig}/{len(runs)} | {_stat(wall)} |")
    lines += ["", f"Total time of this invocation: {time.perf_counter() - t_all:.0f} s (reused runs cost nothing)."]
    text = "\n".join(lines) + "\n"
    atomic_write_text(args.results, text)
    print(text)
    return 0


def _mean_test_p(r) -> float:
    """A run's paired t-test p of Robust vs Random on OoD (the test of means, design §7.5); its
    Wilcoxon p for a results.json that predates it."""
    comp = (r.get("comparisons") or {}).get("robust", {}).get("random", {}).get("ood", {})
    return comp.get("t_p", r["wilcoxon_p"].get("random", {}).get("ood", 1.0))


if __name__ == "__main__":
    sys.exit(main())
