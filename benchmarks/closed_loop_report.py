"""The closed-loop finding's table (design §7.6) from a finished sweep of a closed-loop configuration.

    python benchmarks/closed_loop_report.py runs/final_cl_union            # every robust scheme
    python benchmarks/closed_loop_report.py runs/final_cl_union robust_union

For each robust scheme of the runs it counts, over the seeds, the runs in which its mean
closed-loop regret is below each baseline's (Original, Data Added, Random) with the run's paired
t-test of the mean difference p < 0.05 (the test of means, the verdict's; Wilcoxon's count in
brackets), on OoD series (``closed_loop_ood``) and under the closed-loop attack
(``closed_loop_attack``); and, per seed, its clean closed-loop regret against the best baseline's
and its open-loop clean cost against Original's (the worst seed's ratio is shown). A scheme meets
§7.6 when both counts are at least 8 of 10 against every baseline and no seed's ratio exceeds 1.1.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

BASELINES = ("original", "data_added", "random")
CONDITIONS = ("closed_loop_ood", "closed_loop_attack")


def _runs(sweep: Path) -> list[dict]:
    paths = sorted(sweep.glob("runs/*/seed*/results.json"), key=lambda p: int(p.parent.name[len("seed"):]))
    return [json.loads(p.read_text()) for p in paths]


def _wins(run: dict, scheme: str, baseline: str, cond: str) -> tuple[bool, bool]:
    c = run["comparisons"][scheme][baseline][cond]
    lower = c["mean_diff"] < 0
    return lower and c["t_p"] < 0.05, lower and c["wilcoxon_p"] < 0.05


def report(sweep: Path, schemes: list[str] | None = None) -> str:
    runs = _runs(sweep)
    if not runs:
        raise SystemExit(f"no finished runs under {sweep}/runs/*/seed*/")
    robust = schemes or [s for s, role in runs[0]["roles"].items() if role == "robust"]
    n = len(runs)
    names = runs[0]["labels"]
    head = ["scheme"] + [f"{names['conditions'][c]} vs {names['schemes'][b]}" for c in CONDITIONS for b in BASELINES] + [
        "clean closed loop / best baseline (worst seed)", "open-loop clean / Original (worst seed)", "§7.6"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in robust:
        cells, ok = [], True
        for cond in CONDITIONS:
            for b in BASELINES:
                t = sum(_wins(r, s, b, cond)[0] for r in runs)
                w = sum(_wins(r, s, b, cond)[1] for r in runs)
                ok &= t >= 0.8 * n
                cells.append(f"{t}/{n} (W {w})")
        cl = max(r["schemes"][s]["closed_loop"]["mean"] / min(r["schemes"][b]["closed_loop"]["mean"] for b in BASELINES)
                 for r in runs)
        op = max(r["schemes"][s]["original"]["mean"] / r["schemes"]["original"]["original"]["mean"] for r in runs)
        ok &= cl <= 1.1 and op <= 1.1
        lines.append(f"| {names['schemes'][s]} (`{s}`) | " + " | ".join(cells) + f" | {cl:.3f} | {op:.3f} | {'met' if ok else 'not met'} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(Path(sys.argv[1]), sys.argv[2:] or None))
