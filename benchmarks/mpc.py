"""Benchmark of the MPC controllers: forward and forward + backward time per batch.

Problems (as in the controllers' tests):

* ``arima``: n = m = 1, A = 1, B = −1, Q = R = 1, F = 25, |u| ≤ 0.5, |x| ≤ 1.5; references
  move from x0 towards a level in [−3, 3], so both bounds bind on many rows.
* ``lane_change``: double integrator [px, py, vx, vy] with dt = 0.1, Q = I4, R = I2, F = 20,
  |ax| ≤ 2, |ay| ≤ 1 m/s², 0 ≤ vx ≤ 30 m/s, |vy| ≤ 1 m/s; a lane change (minimum-jerk
  lateral reference over 2 s) with a speed change of up to ±4 m/s.

For every registered controller among ``mpc_cvxpylayers``, ``mpc_qp``, ``mpc_native`` and
``lq_tracking`` (the unconstrained closed form: the lower bound, it solves another problem),
at N ∈ {1, 100, 1000, 4000}: the median wall time of a forward solve and of a forward +
backward pass (gradient of Σu + Σx with respect to x0 and the reference), in float64.
``mpc_native`` runs cold (``warm_start=False``: every call finds its active set from
scratch); a separate row shows it warm-started on the same inputs (the previous call's active
set is then exact, as in a training step whose forecasts barely moved). ``mpc_cvxpylayers``
is not run above N = 1000 by default (``--skip``; about 30 ms per lane-change instance, so
N = 4000 alone would take minutes); skipped cells say so and nothing is extrapolated. Prints
the table, the share of rows with an active bound, and the largest |u − u_cvxpylayers| per
problem, and writes the table to ``benchmarks/results/mpc.md``.

A second table shows whether timings are steady over repeated calls (issue: no thread setting
may stall): for each problem at N = 1000, a fresh warm-started ``mpc_native`` makes
``--steady-calls`` forward + backward calls on references that move by ~1e-3 between calls, with
1 and with 2 torch threads; it reports the first call, the median, the 90th percentile, the
largest call and largest / median.

Usage::

    python benchmarks/mpc.py            # the full run (several minutes)
    python benchmarks/mpc.py --quick    # N ∈ {1, 100}, one repeat: a smoke test
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchmark_problems import PROBLEMS  # noqa: E402 - benchmarks/ itself
from robustgame.registry import available, make

INF = float("inf")
METHODS = ("mpc_cvxpylayers", "mpc_qp", "mpc_native", "mpc_native (warm)", "lq_tracking")
BOUND_KEYS = ("u_min", "u_max", "x_min", "x_max")


# -- measuring ----------------------------------------------------------------------------------
def build(method: str, kwargs: dict[str, Any]) -> Any:
    if method == "lq_tracking":
        return make("controller", "lq_tracking", **{k: v for k, v in kwargs.items() if k not in BOUND_KEYS})
    if method == "mpc_native":
        return make("controller", "mpc_native", **kwargs, warm_start=False)
    if method == "mpc_native (warm)":
        return make("controller", "mpc_native", **kwargs, warm_start=True)
    return make("controller", method, **kwargs)


def time_call(fn: Callable[[], Any], repeats: int, budget: float) -> tuple[float | None, str]:
    """Median seconds of ``fn`` and a note: how many calls were timed and their spread (min–max).

    A first call that takes under a second is a warm-up and is discarded; a slower first call
    (cvxpylayers at large N) is kept as a measurement. Further calls stop after ``repeats``
    or when the timed calls have used ``budget`` seconds.
    """
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times = [] if first < 1.0 else [first]
    while len(times) < repeats and sum(times) < budget:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    spread = f", {fmt_ms(min(times))}–{fmt_ms(max(times))} ms" if len(times) > 1 else ""
    return statistics.median(times), f"{len(times)} run{'s' if len(times) > 1 else ''}{spread}"


def active_share(ctrl: Any, x: torch.Tensor, u: torch.Tensor, tol: float = 1e-7) -> tuple[float, float, float]:
    p = ctrl.problem
    tu = (((u - p.u_min).abs() < tol) | ((u - p.u_max).abs() < tol)).flatten(1).any(1)
    tx = (((x[:, 1:] - p.x_min).abs() < tol) | ((x[:, 1:] - p.x_max).abs() < tol)).flatten(1).any(1)
    return float((tu | tx).double().mean()), float(tu.double().mean()), float(tx.double().mean())


def run(sizes: list[int], repeats: int, max_seconds: float, skip: dict[str, int]) -> tuple[list[dict[str, Any]], list[str]]:
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    registered = set(available("controller"))
    methods = [m for m in METHODS if m.split(" ")[0] in registered]
    missing = [m for m in METHODS if m.split(" ")[0] not in registered]
    if missing:
        notes.append(f"not registered, not measured: {', '.join(missing)}")
    for pname, (problem, draw) in PROBLEMS.items():
        kwargs = problem()
        ctrls = {m: build(m, kwargs) for m in methods}
        for N in sizes:
            x0, ref = draw(N, seed=N)
            # share of rows with an active bound, and agreement with cvxpylayers (float64)
            with torch.no_grad():
                xn, un = ctrls["mpc_native"].solve(x0, ref) if "mpc_native" in ctrls else (None, None)
            if un is not None:
                share, su, sx = active_share(ctrls["mpc_native"], xn, un)
                notes.append(f"{pname} N={N}: a bound is active on {share:.0%} of rows (u {su:.0%}, x {sx:.0%})")
            for method in methods:
                ctrl = ctrls[method]
                cell: dict[str, Any] = {"problem": pname, "N": N, "method": method}
                if N > skip.get(method, 10**9):
                    cell["fwd"] = cell["fwdbwd"] = None
                    cell["note"] = f"skipped at N > {skip[method]} (--skip)"
                    rows.append(cell)
                    continue

                def forward() -> None:
                    with torch.no_grad():
                        ctrl.solve(x0, ref)

                def forward_backward() -> None:
                    a = x0.clone().requires_grad_(True)
                    r = ref.clone().requires_grad_(True)
                    x, u = ctrl.solve(a, r)
                    (x.sum() + u.sum()).backward()

                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    cell["fwd"], n1 = time_call(forward, repeats, max_seconds)
                    cell["fwdbwd"], n2 = time_call(forward_backward, repeats, max_seconds)
                    cell["note"] = f"fwd {n1}, fwd+bwd {n2}"
                    if method == "mpc_cvxpylayers" and un is not None and cell["fwd"] is not None:
                        with torch.no_grad():
                            _, uc = ctrl.solve(x0, ref)
                        cell["du"] = float((uc - un).abs().max())
                rows.append(cell)
                print(f"  {pname:12s} N={N:5d} {method:18s} fwd {fmt_ms(cell['fwd'])} fwd+bwd "
                      f"{fmt_ms(cell['fwdbwd'])}  ({cell['note']})", flush=True)
    return rows, notes


def steady(calls: int, threads_list: tuple[int, ...] = (1, 2), N: int = 1000) -> list[dict[str, Any]]:
    """Per problem and thread count: the times of ``calls`` forward + backward calls of a fresh,
    warm-started ``mpc_native`` on references that move by ~1e-3 between calls."""
    out = []
    n0 = torch.get_num_threads()
    for pname, (problem, draw) in PROBLEMS.items():
        x0, ref = draw(N, seed=7)
        for threads in threads_list:
            torch.set_num_threads(threads)
            ctrl = build("mpc_native (warm)", problem())
            g = torch.Generator().manual_seed(0)
            times = []
            for _ in range(calls):
                r = (ref + 1e-3 * torch.randn(ref.shape, generator=g, dtype=ref.dtype)).requires_grad_(True)
                t0 = time.perf_counter()
                x, u = ctrl.solve(x0, r)
                (x.sum() + u.sum()).backward()
                times.append(time.perf_counter() - t0)
            rest = sorted(times[1:])
            out.append({"problem": pname, "N": N, "threads": threads, "first": times[0],
                        "median": statistics.median(rest), "p90": rest[int(0.9 * (len(rest) - 1))],
                        "min": rest[0], "max": rest[-1]})
            r_ = out[-1]
            print(f"  steady {pname:12s} N={N} {threads} thread(s): first {fmt_ms(r_['first'])} ms, median "
                  f"{fmt_ms(r_['median'])}, p90 {fmt_ms(r_['p90'])}, max {fmt_ms(r_['max'])} ms", flush=True)
    torch.set_num_threads(n0)
    return out


def steady_table(rows: list[dict[str, Any]], calls: int) -> str:
    lines = [f"\n### Steady timings over repeated calls\n",
             f"A fresh warm-started `mpc_native`, {calls} forward + backward calls on references moving by ~1e-3 "
             f"between calls (the first call is listed apart; the statistics are over the other {calls - 1}).\n",
             "| problem | N | threads | first call ms | median ms | p90 ms | min–max ms | max / median |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['problem']} | {r['N']} | {r['threads']} | {fmt_ms(r['first'])} | {fmt_ms(r['median'])} | "
                     f"{fmt_ms(r['p90'])} | {fmt_ms(r['min'])}–{fmt_ms(r['max'])} | {r['max'] / r['median']:.2f} |")
    return "\n".join(lines)


# -- reporting ----------------------------------------------------------------------------------
def fmt_ms(s: float | None) -> str:
    if s is None:
        return "—"
    ms = 1e3 * s
    return f"{ms:.3g}" if ms < 100 else f"{ms:.0f}"


def fmt_us(s: float | None, N: int) -> str:
    if s is None:
        return "—"
    us = 1e6 * s / N
    return f"{us:.3g}" if us < 100 else f"{us:.0f}"


def fmt_ratio(s: float | None, ref: float | None) -> str:
    if s is None or ref is None:
        return "—"
    r = s / ref
    return f"{r:.3g}×" if r < 100 else f"{r:.0f}×"


def table(rows: list[dict[str, Any]]) -> str:
    lines = []
    for pname in PROBLEMS:
        lines.append(f"\n### {pname}\n")
        lines.append("| method | N | fwd ms | fwd µs/inst | fwd vs native | fwd+bwd ms | fwd+bwd µs/inst | "
                     "fwd+bwd vs native | note |")
        lines.append("|---|---|---|---|---|---|---|---|---|")
        for N in sorted({r["N"] for r in rows if r["problem"] == pname}):
            cells = [r for r in rows if r["problem"] == pname and r["N"] == N]
            nat = next((r for r in cells if r["method"] == "mpc_native"), None)
            for r in cells:
                lines.append(
                    f"| {r['method']} | {N} | {fmt_ms(r['fwd'])} | {fmt_us(r['fwd'], N)} | "
                    f"{fmt_ratio(r['fwd'], nat and nat['fwd'])} | {fmt_ms(r['fwdbwd'])} | {fmt_us(r['fwdbwd'], N)} | "
                    f"{fmt_ratio(r['fwdbwd'], nat and nat['fwdbwd'])} | {r.get('note', '')} |"
                )
        dus = [(r["N"], r["du"]) for r in rows if r["problem"] == pname and "du" in r]
        if dus:
            lines.append("")
            lines.append(f"max |u_native − u_cvxpylayers| ({pname}): " + ", ".join(f"N={N}: {d:.2g}" for N, d in dus))
    return "\n".join(lines)


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="N ∈ {1, 100}, one repeat (a smoke test)")
    ap.add_argument("--sizes", type=int, nargs="*", default=None, help="batch sizes (default 1 100 1000 4000)")
    ap.add_argument("--repeats", type=int, default=None, help="timed calls per cell (median; default 5)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (default 1: on a shared, oversubscribed machine several threads per "
                         "process wait on each other and every method gets slower and noisier)")
    ap.add_argument("--max-seconds", type=float, default=30.0,
                    help="stop repeating a cell once its timed calls used this long (default 30)")
    ap.add_argument("--skip", nargs="*", default=["mpc_cvxpylayers=1000"],
                    help="METHOD=N: do not run METHOD above batch size N (default mpc_cvxpylayers=1000)")
    ap.add_argument("--steady-calls", type=int, default=None,
                    help="calls per cell of the steady-timings table (default 31; 5 with --quick; 0: skip it)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "mpc.md")
    args = ap.parse_args(argv)
    sizes = args.sizes or ([1, 100] if args.quick else [1, 100, 1000, 4000])
    repeats = args.repeats or (1 if args.quick else 5)
    skip = {k: int(v) for k, v in (s.split("=") for s in args.skip)}
    torch.set_num_threads(args.threads)

    started = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(f"benchmarks/mpc.py: sizes {sizes}, {repeats} repeats, {args.threads} threads")
    rows, notes = run(sizes, repeats, args.max_seconds, skip)
    text = table(rows)
    calls = args.steady_calls if args.steady_calls is not None else (5 if args.quick else 31)
    if calls > 1 and "mpc_native" in available("controller"):
        text += "\n" + steady_table(steady(calls), calls)
    header = (
        f"# MPC controllers: time per batch\n\n"
        f"Made by `{' '.join(['python benchmarks/mpc.py', *(argv if argv is not None else sys.argv[1:])])}` on {started}: "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{args.threads} thread(s), float64. Median of up to {repeats} timed calls (a first call under 1 s is "
        f"a discarded warm-up; slower first calls count; the note gives the count and the spread, min–max). "
        f"Load average {os.getloadavg()[0]:.1f} at the start (each unit is about one core busy with another "
        f"job). All numbers (and so the ratios) were measured in one run, so a loaded machine makes them "
        f"noisy (repeats varied by tens of percent there).\n\n"
        f"fwd+bwd = forward and the gradient of Σu + Σx with respect to x0 and the reference. "
        f"`mpc_native` is cold (`warm_start=False`); `mpc_native (warm)` re-solves the same inputs "
        f"from the previous call's active set. `lq_tracking` ignores the bounds: a lower bound, "
        f"not a solver of this problem. \"—\" = not measured (see note); nothing is extrapolated.\n"
    )
    body = header + text + "\n\n" + "\n".join(f"- {n}" for n in notes) + "\n"
    print(text)
    for n in notes:
        print(n)
    write_atomic(args.out, body)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
