"""Scaling benchmark of the MPC controllers at robot sizes: how time grows with n, F and N.

Problem (``benchmark_problems.robot_problem``): k decoupled double integrators (n = 2k, m = k,
dt = 0.1, Q = I, R = I), |u| ≤ 1, and in a second pass |v| ≤ 2 on every velocity too; x0 ~
3·N(0, 1), references random walks, so a bound binds on every row. Three sweeps around a base
point, each point with input bounds only and with state bounds:

* n: k ∈ {1, 3, 6, 12} (n = 2 .. 24), F = 25, N = 256;
* F: F ∈ {12, 25, 50, 100}, n = 12, N = 256;
* N: N ∈ {64, 256, 1000}, n = 6, F = 25.

Methods, side by side in one run, float64, one torch thread, forward + backward of a fixed
weighted sum of u with respect to the reference:

* ``lq_tracking``: the unconstrained closed form (it ignores the bounds): the floor;
* ``mpc_native`` warm: the median of ``--calls`` calls whose references move by ``--move``
  (a game's outer and PGD steps), each warm-started from the call before, alternating call by
  call with ``lq_tracking``'s on the same references (so that load changes hit both alike);
  ``cold``: the first call of a fresh controller (no warm start);
* ``mpc_qp`` (PIQP per row) and mpc.pytorch (PyPI ``mpc`` 0.0.6, box-DDP; input bounds only: it
  has no state bounds) on the first ``--slow-rows`` rows of the batch, one call each;
* ``mpc_cvxpylayers`` on the first ``--cvx-rows`` rows, where F·m ≤ 150.

Every method's plan is compared with ``mpc_native``'s on the rows it solved: the largest |Δu| and
the largest relative excess of its objective (the MPC cost of its plan, rolled out) over
``mpc_native``'s; a method whose objective is lower than ``mpc_native``'s by more than 1e-6
relative would be flagged (none is expected: ``mpc_native`` is exact). Growth: the exponent b of a
least-squares fit time ∝ x^b over each sweep. Writes ``benchmarks/results/scale.md``.

Usage::

    python benchmarks/scale.py            # the full sweep (a few minutes on 2 idle cores)
    python benchmarks/scale.py --quick    # a smaller sweep, fewer calls: a smoke test
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib
import math
import os
import platform
import statistics
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from benchmark_problems import robot_draw, robot_problem  # noqa: E402 - benchmarks/ itself
from robustgame.registry import make  # noqa: E402

BOUND_KEYS = ("u_min", "u_max", "x_min", "x_max")
#: sweep name -> (the varied quantity, its values, (k, F, N) as a function of the value)
SWEEPS: dict[str, tuple[str, tuple[int, ...], Callable[[int], tuple[int, int, int]]]] = {
    "n": ("n", (2, 6, 12, 24), lambda v: (v // 2, 25, 256)),
    "F": ("F", (12, 25, 50, 100), lambda v: (6, v, 256)),
    "N": ("N", (64, 256, 1000), lambda v: (3, 25, v)),
}
QUICK: dict[str, tuple[int, ...]] = {"n": (2, 6, 12), "F": (12, 25), "N": (64, 256)}


def load() -> str:
    try:
        a, b, c = os.getloadavg()
        return f"{a:.2f} {b:.2f} {c:.2f}"
    except OSError:
        return "unknown"


def mpc_pytorch() -> Any | None:
    """The ``mpc`` package (mpc.pytorch), or ``None`` when it is not installed. Imported with this
    folder off ``sys.path``: ``benchmarks/mpc.py`` would shadow it."""
    saved = list(sys.path)
    shadow = sys.modules.pop("mpc", None)
    try:
        sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return importlib.import_module("mpc.mpc")
    except ImportError:
        return None
    finally:
        sys.path[:] = saved
        if shadow is not None:
            sys.modules["mpc"] = shadow


class MPCPyTorch:
    """Our MPC problem (input bounds, C = I, E = 0) as mpc.pytorch's box-constrained LQR.

    mpc.pytorch's stage t = 0..T−1 costs ½τ_tᵀCτ_t + cᵀτ_t with τ_t = [x_t; u_t] and steps
    x_{t+1} = [A B]τ_t; ours costs x_1..x_F and u_0..u_{F−1}. With T = F + 1 stages, stage 0 costs
    u_0 only, stage F costs x_F and a tiny ridge on u_F (which moves nothing: there is no x_{F+1}),
    and C = 2·blkdiag(Q, R), c = −2Q r_t (the same objective up to a constant).
    """

    def __init__(self, module: Any, kw: dict[str, Any], eps: float = 1e-9, lqr_iter: int = 100) -> None:
        self.M, self.kw, self.eps, self.lqr_iter = module, kw, eps, lqr_iter
        self.A = torch.as_tensor(kw["A"], dtype=torch.float64)
        self.B = torch.as_tensor(kw["B"], dtype=torch.float64)
        self.Q = torch.as_tensor(kw["Q"], dtype=torch.float64)
        self.R = torch.as_tensor(kw["R"], dtype=torch.float64)
        self.F = kw["horizon"]

    def solve(self, x0: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """u ``[N, F, m]`` (differentiable in ref through mpc.pytorch's own backward)."""
        from mpc.mpc import LinDx, QuadCost  # noqa: PLC0415 - imported by mpc_pytorch() first

        N, F = x0.shape[0], self.F
        n, m = self.B.shape
        T = F + 1
        d = torch.float64
        Cx = torch.zeros(T, N, n + m, n + m, dtype=d)
        Cx[1:, :, :n, :n] = 2 * self.Q
        Cx[:F, :, n:, n:] = 2 * self.R
        Cx[F, :, n:, n:] = 1e-8 * torch.eye(m, dtype=d)
        zero = ref.new_zeros(1, N, n)
        cx = torch.cat([torch.cat([zero, -2 * (ref @ self.Q).transpose(0, 1)], 0), ref.new_zeros(T, N, m)], 2)
        dyn = torch.cat([self.A, self.B], 1).expand(T, N, n, n + m)
        lo = torch.full((T, N, m), float(self.kw["u_min"]), dtype=d)
        ctrl = self.M.MPC(n, m, T, u_lower=lo, u_upper=-lo, lqr_iter=self.lqr_iter, eps=self.eps,
                          exit_unconverged=False, verbose=-1, n_batch=N, backprop=True)
        _, u, _ = ctrl(x0, QuadCost(Cx, cx), LinDx(dyn))
        return u[:F].transpose(0, 1)


@dataclass
class Cell:
    """One method at one point: times in seconds (``None``: not run) and the comparison with mpc_native."""

    method: str
    rows: int
    median: float | None = None
    low: float | None = None
    high: float | None = None
    calls: int = 0
    first: float | None = None
    du: float | None = None  # max |u − u_native|
    excess: float | None = None  # max relative (J − J_native) / |J_native|
    note: str = ""


@dataclass
class Point:
    sweep: str
    k: int
    F: int
    N: int
    state_bounds: bool
    cells: list[Cell] = field(default_factory=list)
    active_rows: float = 0.0
    active_mean: float = 0.0


def fwd_bwd(solve: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], x0: torch.Tensor, ref: torch.Tensor,
            w: torch.Tensor) -> tuple[float, torch.Tensor]:
    """Seconds of one forward + backward of ⟨w, u⟩ w.r.t. the reference, and u (detached)."""
    r = ref.clone().requires_grad_(True)
    t0 = time.perf_counter()
    u = solve(x0, r)
    (u * w).sum().backward()
    return time.perf_counter() - t0, u.detach()


def objective(problem: Any, x0: torch.Tensor, ref: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """``[N]`` the MPC cost of the plan u rolled out from x0 (the objective every method minimises)."""
    A, B = problem.A, problem.B
    x, xs = x0, []
    for t in range(u.shape[1]):
        x = x @ A.T + u[:, t] @ B.T
        xs.append(x)
    X = torch.stack([x0, *xs], 1)
    return problem.cost(X, u, ref)


def run_point(pt: Point, args: argparse.Namespace, mpt: Any | None) -> None:
    kw = robot_problem(pt.k, pt.F, pt.state_bounds)
    x0, ref = robot_draw(pt.N, seed=pt.k * 1000 + pt.F + pt.N, k=pt.k, horizon=pt.F, state_bounds=pt.state_bounds)
    g = torch.Generator().manual_seed(1)
    w = torch.randn(pt.N, pt.F, pt.k, generator=g, dtype=torch.float64)
    moves = [args.move * torch.randn(ref.shape, generator=g, dtype=ref.dtype) for _ in range(args.calls)]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lq = make("controller", "lq_tracking", **{a: b for a, b in kw.items() if a not in BOUND_KEYS})
        native = make("controller", "mpc_native", **kw)
        solve_lq = lambda a, r: lq.solve(a, r)[1]  # noqa: E731
        solve_nat = lambda a, r: native.solve(a, r)[1]  # noqa: E731
        fwd_bwd(solve_lq, x0, ref, w)
        first, u_nat = fwd_bwd(solve_nat, x0, ref, w)
        # the two alternate call by call, so that a change of the machine's load hits both alike
        t_lq, t_nat = [], []
        for dm in moves:
            t_lq.append(fwd_bwd(solve_lq, x0, ref + dm, w)[0])
            t_nat.append(fwd_bwd(solve_nat, x0, ref + dm, w)[0])
        cell_lq = Cell("lq_tracking", pt.N, statistics.median(t_lq), min(t_lq), max(t_lq), len(t_lq))
        cell_nat = Cell("mpc_native", pt.N, statistics.median(t_nat), min(t_nat), max(t_nat), len(t_nat), first)
        pt.cells += [cell_lq, cell_nat]
        p = native.problem
        held = ((u_nat - p.u_max).abs() < 1e-9) | ((u_nat - p.u_min).abs() < 1e-9)
        pt.active_mean = float(held.flatten(1).sum(1).double().mean())
        pt.active_rows = native.last_stats.active_share  # after the last call
        J_nat = objective(p, x0, ref, u_nat)

        def compare(cell: Cell, u: torch.Tensor) -> None:
            r = u.shape[0]
            cell.du = float((u - u_nat[:r]).abs().max())
            J = objective(p, x0[:r], ref[:r], u)
            cell.excess = float(((J - J_nat[:r]) / J_nat[:r].abs()).max())

        rows = min(pt.N, args.slow_rows)
        qp = make("controller", "mpc_qp", **kw)
        t, u = fwd_bwd(lambda a, r: qp.solve(a, r)[1], x0[:rows], ref[:rows], w[:rows])
        cell = Cell("mpc_qp", rows, t, t, t, 1)
        compare(cell, u)
        pt.cells.append(cell)
        if mpt is None:
            pt.cells.append(Cell("mpc.pytorch", 0, note="not installed (pip install --no-deps mpc==0.0.6)"))
        elif pt.state_bounds:
            pt.cells.append(Cell("mpc.pytorch", 0, note="no state bounds"))
        else:
            solver = MPCPyTorch(mpt, kw)
            t, u = fwd_bwd(solver.solve, x0[:rows], ref[:rows], w[:rows])
            cell = Cell("mpc.pytorch", rows, t, t, t, 1)
            compare(cell, u)
            pt.cells.append(cell)
        if pt.F * pt.k <= 150 and args.cvx_rows:
            try:
                cvx = make("controller", "mpc_cvxpylayers", **kw)
                rc = min(pt.N, args.cvx_rows)
                fwd_bwd(lambda a, r: cvx.solve(a, r)[1], x0[:1], ref[:1], w[:1])  # builds the layer
                t, u = fwd_bwd(lambda a, r: cvx.solve(a, r)[1], x0[:rc], ref[:rc], w[:rc])
                cell = Cell("mpc_cvxpylayers", rc, t, t, t, 1)
                compare(cell, u)
            except Exception as exc:  # noqa: BLE001 - an optional backend: say why, go on
                cell = Cell("mpc_cvxpylayers", 0, note=f"failed: {type(exc).__name__}")
        else:
            cell = Cell("mpc_cvxpylayers", 0, note="F·m > 150 (tens of seconds for 4 rows)")
        pt.cells.append(cell)


# -- reporting ----------------------------------------------------------------------------------------
def ms(s: float | None) -> str:
    if s is None:
        return "—"
    v = 1e3 * s
    return f"{v:.3g}" if v < 100 else f"{v:.0f}"


def exponent(xs: list[float], ts: list[float | None]) -> str:
    pairs = [(math.log(x), math.log(t)) for x, t in zip(xs, ts) if t]
    if len(pairs) < 2 or len(pairs) < len(xs):
        return "—"
    mx = sum(a for a, _ in pairs) / len(pairs)
    my = sum(b for _, b in pairs) / len(pairs)
    b = sum((a - mx) * (c - my) for a, c in pairs) / sum((a - mx) ** 2 for a, _ in pairs)
    return f"{b:.2f}"


def report(points: list[Point], args: argparse.Namespace, started: str, load_start: str) -> str:
    out = [
        "# Scaling of the MPC controllers at robot sizes\n",
        f"Made by `python benchmarks/scale.py {' '.join(args.argv)}`".rstrip() + f" on {started}: "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{torch.get_num_threads()} torch thread, float64. Load average (1, 5, 15 min) {load_start} at the start and "
        f"{load()} at the end (each unit is about one core busy with another job; this machine is shared).\n",
        "Problem: k decoupled double integrators (n = 2k, m = k, dt = 0.1, Q = I, R = I), |u| ≤ 1 (and, "
        "\"+ state\", |v| ≤ 2), x0 ~ 3·N(0, 1), random-walk references (`benchmark_problems.robot_problem`). "
        "Times: forward + backward of a weighted sum of u with respect to the reference, ms. `mpc_native` "
        f"warm: median (min–max) of {args.calls} calls whose references move by {args.move:g}·N(0, 1) per "
        "entry, each warm-started from the one before; cold: the first call of a fresh controller. "
        "`lq_tracking` ignores the bounds (the floor). `mpc_qp`, mpc.pytorch and `mpc_cvxpylayers` ran "
        "once on the first rows of the batch (their row count is given); nothing is extrapolated. "
        "Δu: the largest difference from `mpc_native`'s plan on those rows; ΔJ: the largest relative "
        "excess of the method's objective over `mpc_native`'s (positive: `mpc_native` is better).\n",
    ]
    for sweep, (var, values, _) in SWEEPS.items():
        pts = [p for p in points if p.sweep == sweep]
        if not pts:
            continue
        out.append(f"\n## Sweep over {var}\n")
        out.append("| bounds | n | m | F | N | active bounds / row | lq_tracking | mpc_native warm | native / lq | "
                   "mpc_native cold | mpc_qp | mpc.pytorch | mpc_cvxpylayers |")
        out.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for p in pts:
            c = {cell.method: cell for cell in p.cells}
            lq, nat = c["lq_tracking"], c["mpc_native"]

            def slow(name: str) -> str:
                cell = c.get(name)
                if cell is None or cell.median is None:
                    return "— " + (f"({cell.note})" if cell is not None and cell.note else "")
                agree = f"; Δu {cell.du:.1g}, ΔJ {cell.excess:.1g}" if cell.du is not None else ""
                flag = " ✗" if cell.excess is not None and cell.excess < -1e-6 else ""
                return f"{ms(cell.median)} ({cell.rows} rows{agree}){flag}"

            out.append(
                f"| {'input + state' if p.state_bounds else 'input'} | {2 * p.k} | {p.k} | {p.F} | {p.N} | "
                f"{p.active_mean:.0f} of {p.F * p.k} | {ms(lq.median)} ({ms(lq.low)}–{ms(lq.high)}) | "
                f"{ms(nat.median)} ({ms(nat.low)}–{ms(nat.high)}) | {nat.median / lq.median:.1f}× | {ms(nat.first)} | "
                f"{slow('mpc_qp')} | {slow('mpc.pytorch')} | {slow('mpc_cvxpylayers')} |")
        out.append("")
        out.append(f"Fitted exponent b of time ∝ {var}^b over this sweep:\n")
        out.append("| bounds | lq_tracking | mpc_native warm | mpc_native cold | mpc_qp | mpc.pytorch |")
        out.append("|---|---|---|---|---|---|")
        for sb in (False, True):
            ps = [p for p in pts if p.state_bounds == sb]
            if not ps:
                continue
            xs = [float({"n": 2 * p.k, "F": p.F, "N": p.N}[sweep]) for p in ps]

            def col(name: str, attr: str = "median", per_row_fixed: bool = False) -> str:
                ts = [getattr(next(cell for cell in p.cells if cell.method == name), attr) for p in ps]
                if per_row_fixed and sweep == "N":
                    return "— (fixed row count)"
                return exponent(xs, ts)

            out.append(f"| {'input + state' if sb else 'input'} | {col('lq_tracking')} | {col('mpc_native')} | "
                       f"{col('mpc_native', 'first')} | {col('mpc_qp', per_row_fixed=True)} | "
                       f"{col('mpc.pytorch', per_row_fixed=True)} |")
    bad = [(p, cell) for p in points for cell in p.cells if cell.excess is not None and cell.excess < -1e-6]
    out.append("\n## Agreement\n")
    if bad:
        out.append("Methods whose objective was lower than `mpc_native`'s by more than 1e-6 relative: " + ", ".join(
            f"{cell.method} at n={2 * p.k}, F={p.F}, N={p.N} ({cell.excess:.2g})" for p, cell in bad))
    else:
        worst = max((cell.excess for p in points for cell in p.cells if cell.excess is not None), default=None)
        out.append("No method's objective was lower than `mpc_native`'s by more than 1e-6 relative on any row "
                   f"(the largest excess of any method over mpc_native: {worst:.2g}).")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a smaller sweep, 3 calls, 8 slow rows (a smoke test)")
    ap.add_argument("--calls", type=int, default=None, help="warm calls per cell (median; default 9, 3 with --quick)")
    ap.add_argument("--move", type=float, default=1e-2, help="std of the reference's move between calls (default 1e-2)")
    ap.add_argument("--slow-rows", type=int, default=None, help="rows for mpc_qp and mpc.pytorch (default 32, 8 with --quick)")
    ap.add_argument("--cvx-rows", type=int, default=4, help="rows for mpc_cvxpylayers (default 4; 0 skips it)")
    ap.add_argument("--sweeps", nargs="*", default=list(SWEEPS), choices=list(SWEEPS), help="which sweeps (default all)")
    ap.add_argument("--no-state-bounds", action="store_true", help="input bounds only")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "scale.md")
    args = ap.parse_args(argv)
    args.argv = list(argv if argv is not None else sys.argv[1:])
    args.calls = args.calls or (3 if args.quick else 9)
    args.slow_rows = args.slow_rows or (8 if args.quick else 32)
    torch.set_num_threads(1)
    started = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    load_start = load()
    mpt = mpc_pytorch()
    points = []
    for sweep in args.sweeps:
        _, values, at = SWEEPS[sweep]
        for v in (QUICK[sweep] if args.quick else values):
            k, F, N = at(v)
            for sb in ((False,) if args.no_state_bounds else (False, True)):
                if any(p.k == k and p.F == F and p.N == N and p.state_bounds == sb for p in points):
                    old = next(p for p in points if p.k == k and p.F == F and p.N == N and p.state_bounds == sb)
                    points.append(Point(sweep, k, F, N, sb, old.cells, old.active_rows, old.active_mean))
                    continue
                pt = Point(sweep, k, F, N, sb)
                t0 = time.perf_counter()
                run_point(pt, args, mpt)
                points.append(pt)
                nat = next(c for c in pt.cells if c.method == "mpc_native")
                lq = next(c for c in pt.cells if c.method == "lq_tracking")
                print(f"  {sweep}: n={2 * k:3d} F={F:3d} N={N:5d} {'x+u' if sb else 'u  '}: lq {ms(lq.median)} ms, "
                      f"native {ms(nat.median)} ms ({nat.median / lq.median:.1f}x), cold {ms(nat.first)} ms "
                      f"[{time.perf_counter() - t0:.0f} s]", flush=True)
    text = report(points, args, started, load_start)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
