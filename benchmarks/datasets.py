"""Summary of every dataset at full size: sizes, speed ranges, lane-change shares, generation time.

Generates into a fresh temporary cache (so the times are generation, not loading), prints a
Markdown report and writes it to ``benchmarks/results/datasets.md``.

    .venv/bin/python benchmarks/datasets.py                  # full sizes (a few minutes on one core)
    .venv/bin/python benchmarks/datasets.py --quick          # small sizes, a smoke run
    .venv/bin/python benchmarks/datasets.py --workers 2      # lane-change trials on 2 processes
    .venv/bin/python benchmarks/datasets.py --highd-root DIR # also summarise real highD-format data
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robustgame import make  # noqa: E402


def _fmt(x, nd=3):
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(_fmt(v, nd) for v in x) + "]"
    return str(x)


def arima_section(seed: int, quick: bool) -> list[str]:
    sizes = dict(n_train=400, n_test=100, n_ood=100) if quick else {}
    ds = make("dataset", "arima", seed=seed, **sizes)
    lines = ["## arima", "", "| split | N | σ | min s | max s | levels μ/(1-α) (min / median / max) | seconds |",
             "|---|---|---|---|---|---|---|"]
    for split in ds.split_names:
        t0 = time.perf_counter()
        td = ds.split(split)
        dt = time.perf_counter() - t0
        m = ds.metadata(split)
        s = np.concatenate([td["history"].numpy().ravel(), td["future"].numpy().ravel()])
        if split == "real":
            sigma, lev = "-", "-"
        else:
            sigma = _fmt(float(m["sigma"]), 2)
            level = m["mu"] / (1 - m["alpha"])
            lev = f"{level.min():.3f} / {np.median(level):.3f} / {level.max():.3f}"
        lines.append(f"| {split} | {td.batch_size[0]} | {sigma} | {s.min():.3f} | {s.max():.3f} | {lev} | {dt:.3f} |")
    m = ds.metadata("real")
    names = list(m["series_names"])
    counts = np.bincount(m["source"], minlength=len(names))
    lines += ["", "Real split (statsmodels series, H = F = 25, stride 5): "
              + ", ".join(f"{n} {c}" for n, c in zip(names, counts)), "",
              f"Normalizer (fit on train): {ds.normalizer}", ""]
    return lines


def lane_change_section(seed: int, behaviour: str, quick: bool, workers: int, cache_dir: str) -> list[str]:
    sizes = dict(n_train=40, n_test=10, n_ood=10, n_extra=10) if quick else {}
    ds = make("dataset", "lane_change", seed=seed, behaviour=behaviour, cache_dir=cache_dir, workers=workers,
              **sizes)
    lines = [f"## lane_change, behaviour={behaviour!r}", "",
             "| split | N | trials | accepted | rejected: crash / incomplete / ego LC outside / speed | vx range [m/s] "
             "| max abs vy | ego LC in future | other LC in window | both | ego first | ego yields | seconds |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    total = 0.0
    for split in ds.split_names:
        s = ds.summary(split)
        total += s["generation_seconds"]
        lines.append(
            f"| {split} | {s['n']} | {s['n_trials']} | {100 * s['acceptance']:.1f}% | {s['rejected_crashed']} / "
            f"{s['rejected_incomplete']} / {s['rejected_ego_lc_outside']} / {s['rejected_speed']} | "
            f"{_fmt(s['vx_range'], 1)} | {s['vy_absmax']:.2f} | {100 * s['ego_lc_in_future']:.0f}% | "
            f"{100 * s['other_lc_in_window']:.0f}% | {100 * s['both_lc_in_window']:.0f}% | "
            f"{100 * s['ego_first']:.0f}% | "
            f"{100 * s['ego_yields']:.0f}% | {s['generation_seconds']:.1f} |")
    n_all = sum(ds.summary(sp)["n"] for sp in ds.split_names)
    lines += ["", f"Total generation: {total:.1f} s for {n_all} windows ({n_all / max(total, 1e-9):.1f} windows/s, "
              f"workers={workers}).", ""]
    return lines


def highd_section(root: str, seed: int) -> list[str]:
    ds = make("dataset", "highd", root=root, seed=seed)
    lines = ["## highd", "", "| split | N | vx range [m/s] |", "|---|---|---|"]
    for split in ds.split_names:
        td = ds.split(split)
        if td.batch_size[0]:
            v = td["history"][..., [2, 6]]
            lines.append(f"| {split} | {td.batch_size[0]} | [{v.min():.1f}, {v.max():.1f}] |")
        else:
            lines.append(f"| {split} | 0 | - |")
    return lines + [""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--highd-root", default=None)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "datasets.md"))
    args = ap.parse_args()
    lines = ["# Dataset summary", "",
             f"`benchmarks/datasets.py{' --quick' if args.quick else ''} --seed {args.seed} --workers {args.workers}`"
             f" on {platform.node() or 'unknown'} ({os.cpu_count()} CPUs, Python {platform.python_version()}), "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. Times are fresh generation (empty cache) "
             f"and depend on the load of the machine.", ""]
    lines += arima_section(args.seed, args.quick)
    with tempfile.TemporaryDirectory() as tmp:
        for behaviour in ("negotiate", "stock"):
            lines += lane_change_section(args.seed, behaviour, args.quick, args.workers, tmp)
    lines += ["Columns: *ego LC in future*: the ego crosses the lane midline inside the 20-step future; "
              "*other LC in window*: the other car crosses it inside the 40-step window; *ego first*: the ego "
              "changes lanes before the other car; *ego yields*: the ego had the yielding role (negotiate only; "
              "in stock mode the role is drawn but unused).", ""]
    if args.highd_root:
        lines += highd_section(args.highd_root, args.seed)
    else:
        lines += ["## highd", "", "highD cannot be shipped; pass `--highd-root DIR` to summarise your copy. The "
                  "loader is tested on highD-format files written by tests/datasets/highd_fixture.py.", ""]
    text = "\n".join(lines)
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = out.with_suffix(".md.tmp")
    tmp_out.write_text(text + "\n")
    os.replace(tmp_out, out)


if __name__ == "__main__":
    main()
