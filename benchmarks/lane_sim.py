"""Milliseconds per lane-swap trial: highway-env's own methods (old) against the fast path (new).

``simulate_trial(..., reference=True)`` steps the cars with ``SwapDriver`` (highway-env's
unmodified IDM/MOBIL/kinematics: the implementation before the fast path), the default with
``_FastCar`` (the same arithmetic on Python floats, fused into a few methods per car and step). For each regime x behaviour the same seeds are simulated both ways,
interleaved (old, new, then new, old on the next repeat), one thread; every pair of results is
checked bit for bit (states, crashed, ego_yields). Writes ``benchmarks/results/lane_sim.md``.

Usage::

    python benchmarks/lane_sim.py             # 75 seeds x 4 regime/behaviour pairs, 4 repeats (~2 min idle)
    python benchmarks/lane_sim.py --quick     # 10 seeds, 2 repeats: a smoke run
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from importlib import metadata  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robustgame.datasets import _highway_sim as sim  # noqa: E402


def _time_block(seeds, regime, behaviour, reference):
    t0 = time.perf_counter()
    out = [sim.simulate_trial(s, sim.REGIMES[regime], behaviour, reference=reference) for s in seeds]
    return (time.perf_counter() - t0) / len(seeds) * 1e3, out


def _same(a, b) -> bool:
    """Identical results, states compared as bytes."""
    sa, sb = a["states"], b["states"]
    return sa.shape == sb.shape and sa.tobytes() == sb.tobytes() and a["crashed"] == b["crashed"] \
        and a["ego_yields"] == b["ego_yields"]


def _fmt(xs) -> str:
    return f"{statistics.median(xs):.1f} [{min(xs):.1f}, {max(xs):.1f}]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=75, help="seeds per regime x behaviour")
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "lane_sim.md")
    args = ap.parse_args()
    n_seeds, repeats = (10, 2) if args.quick else (args.seeds, args.repeats)
    seeds = list(range(n_seeds))
    combos = [(r, b) for r in ("in", "ood") for b in sim.BEHAVIOURS]
    load0 = os.getloadavg()
    sim.simulate_trial(0, sim.REGIMES["in"])  # warm-up (imports, caches)
    sim.simulate_trial(0, sim.REGIMES["in"], reference=True)
    times = {(c, ref): [] for c in combos for ref in (True, False)}
    n_checked = n_equal = 0
    for rep in range(repeats):
        for regime, behaviour in combos:
            order = (True, False) if rep % 2 == 0 else (False, True)
            res = {}
            for ref in order:
                ms, res[ref] = _time_block(seeds, regime, behaviour, ref)
                times[((regime, behaviour), ref)].append(ms)
            if rep == 0:  # the same seeds every repeat: check each distinct trial once
                for a, b in zip(res[True], res[False]):
                    n_checked += 1
                    n_equal += _same(a, b)
        print(f"repeat {rep + 1}/{repeats} done", flush=True)
    load1 = os.getloadavg()

    rows = []
    all_old, all_new = [], []
    for c in combos:
        old, new = times[(c, True)], times[(c, False)]
        ratios = [o / n for o, n in zip(old, new)]
        rows.append(f"| {c[0]} | {c[1]} | {_fmt(old)} | {_fmt(new)} | {_fmt(ratios)} |")
        all_old.append(old)
        all_new.append(new)
    # all four pairs together: the mean over pairs of each repeat
    old_rep = [statistics.fmean(o[r] for o in all_old) for r in range(repeats)]
    new_rep = [statistics.fmean(n[r] for n in all_new) for r in range(repeats)]
    rows.append(f"| all | all | {_fmt(old_rep)} | {_fmt(new_rep)} | "
                f"{_fmt([o / n for o, n in zip(old_rep, new_rep)])} |")
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "?"
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    lines = [
        "# Lane-swap simulation: ms per trial, highway-env's methods (old) vs the fast path (new)",
        "",
        f"`benchmarks/lane_sim.py --seeds {n_seeds} --repeats {repeats}`{' --quick' if args.quick else ''} at "
        f"commit {commit} (plus the working tree), {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"on {platform.node()} ({os.cpu_count()} CPUs, {cpu}), one thread, Python {platform.python_version()}, "
        f"numpy {np.__version__}, highway-env {metadata.version('highway-env')}.",
        "",
        f"Load average (1, 5, 15 min): {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} at the start, "
        f"{load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} at the end (2 cores shared with other work).",
        "",
        f"One trial: 10 s (100 records at 0.1 s, 200 road steps of 2 cars at 20 Hz). {n_seeds} seeds per row, "
        f"old and new interleaved; median [min, max] over {repeats} repeats of the ms per trial "
        f"averaged over the row's seeds; ratio = old / new per repeat.",
        "",
        "| regime | behaviour | old ms/trial | new ms/trial | old / new |",
        "|---|---|---|---|---|",
        *rows,
        "",
        f"Bit-identical (states, crashed, ego_yields): {n_equal} of {n_checked} trials.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    if n_equal != n_checked:
        sys.exit(f"{n_checked - n_equal} trials differ between the two paths")


if __name__ == "__main__":
    main()
