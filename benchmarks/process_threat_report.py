"""Tables of the process-level threat model's runs (design §7.4; docs/reproduction.md, "A
process-level threat model").

It reads finished runs::

    python benchmarks/process_threat_report.py dev   runs/process_dev      # budget choice, validation only
    python benchmarks/process_threat_report.py seeds runs/arima_process    # the per-seed table
    python benchmarks/process_threat_report.py dev-closed-loop runs/cl_dev  # budget choice, closed loop

``dev`` reads only each run's ``validation`` extra test set (the selection split scored as a
test set) and the model-selection score: nothing of the test or OoD sets. ``seeds`` prints, per
seed, robust_process against Random, Original and Robust (PGD) on OoD (paired t-test of the mean
difference, the verdict's test, and Wilcoxon beside it), its clean cost against Original's
(improvement of the mean: negative where it is higher), Robust (PGD) against Random on OoD, and
every scheme's mean cost under ``attack`` and ``process_attack``; an improvement is
100·(baseline − scheme)/baseline, bold where it is positive with t p < 0.05.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from scipy import stats

NEW = "robust_process"


def _runs(sweep: Path):
    for path in sorted(sweep.glob("runs/*/seed*/results.json")):
        yield path.parent.parent.name, int(path.parent.name[len("seed"):]), json.loads(path.read_text())


def _mean(r, scheme, cond):
    return float(np.mean(r["schemes"][scheme][cond]["per_sample"]))


def _tests(r, cond, a, b):
    x, y = (np.asarray(r["schemes"][s][cond]["per_sample"]) for s in (a, b))
    return (float((y.mean() - x.mean()) / y.mean() * 100), float(stats.ttest_rel(x, y).pvalue),
            float(stats.wilcoxon(x, y).pvalue))


def dev(sweep: Path) -> None:
    rows: dict[str, list] = {}
    print("| point | seed | Original, validation clean | robust_process, validation clean | ratio | selection score (best) |")
    print("|---|---|---|---|---|---|")
    for point, seed, r in _runs(sweep):
        o, p = _mean(r, "original", "validation"), _mean(r, NEW, "validation")
        best = (r.get("selection") or {}).get(NEW, {}) or {}
        print(f"| {point} | {seed} | {o:.5g} | {p:.5g} | {p / o:.3f} | {best.get('best_score', float('nan')):.4g} |")
        rows.setdefault(point, []).append((o, p))
    print()
    print("| point | mean Original | mean robust_process | ratio of the means |")
    print("|---|---|---|---|")
    for point, v in rows.items():
        o, p = np.mean([a for a, _ in v]), np.mean([b for _, b in v])
        print(f"| {point} | {o:.5g} | {p:.5g} | {p / o:.3f} |")


def seeds(sweep: Path) -> None:
    def cell(r, cond, b):
        imp, tp, wp = _tests(r, cond, NEW, b)
        win = imp > 0 and tp < 0.05
        return f"{'**' if win else ''}{imp:+.1f} % (t {tp:.2g}; W {wp:.2g}){'**' if win else ''}", win, imp > 0 and wp < 0.05

    head = ("| seed | OoD vs Random | OoD vs Original | OoD vs Robust (PGD) | clean vs Original | Robust (PGD): OoD vs "
            "Random | attack: Original / Random / PGD / process | process_attack: Original / Random / PGD / process |")
    print(head)
    print("|" + "---|" * 8)
    counts = {b: [0, 0] for b in ("random", "original", "robust_pgd")}
    n = 0
    for _, seed, r in _runs(sweep):
        n += 1
        cells = []
        for b in ("random", "original", "robust_pgd"):
            text, t_win, w_win = cell(r, "ood", b)
            counts[b][0] += t_win
            counts[b][1] += w_win
            cells.append(text)
        clean, tp, _ = _tests(r, "original", NEW, "original")
        imp, ptp, pwp = _tests(r, "ood", "robust_pgd", "random")
        counts.setdefault("pgd_vs_random", [0, 0])
        counts["pgd_vs_random"][0] += imp > 0 and ptp < 0.05
        counts["pgd_vs_random"][1] += imp > 0 and pwp < 0.05
        pgd = f"{imp:+.1f} % (t {ptp:.2g}; W {pwp:.2g})"
        att = " / ".join(f"{_mean(r, s, 'attack'):.4g}" for s in ("original", "random", "robust_pgd", NEW))
        proc = " / ".join(f"{_mean(r, s, 'process_attack'):.4g}" for s in ("original", "random", "robust_pgd", NEW))
        print(f"| {seed} | {' | '.join(cells)} | {clean:+.1f} % (t {tp:.2g}) | {pgd} | {att} | {proc} |")
    print()
    for b, (t, w) in counts.items():
        who = "robust_pgd below random" if b == "pgd_vs_random" else f"{NEW} below {b}"
        print(f"OoD, {who}: {t}/{n} seeds by the paired t-test (p < 0.05), {w}/{n} by Wilcoxon")
    means = {}
    for _, _, r in _runs(sweep):
        for s in r["schemes"]:
            for c in r["schemes"][s]:
                means.setdefault((s, c), []).append(_mean(r, s, c))
    conds = sorted({c for _, c in means}, key=["original", "ood", "attack", "process_attack", "noisier",
                                                "heavier_ma"].index)
    print()
    print("| scheme | " + " | ".join(conds) + " |")
    print("|---|" + "---|" * len(conds))
    for s in ("original", "random", "robust_pgd", NEW):
        print(f"| {s} | " + " | ".join(f"{np.mean(means[(s, c)]):.4g}" for c in conds) + " |")


def dev_closed_loop(sweep: Path) -> None:
    rows: dict[str, list] = {}
    print("| point | seed | closed loop: Original / robust_process | closed-loop attack: Original / robust_process "
          "| score (sum) | open-loop clean / Original's |")
    print("|---|---|---|---|---|---|")
    for point, seed, r in _runs(sweep):
        cl, cla = (_mean(r, NEW, c) for c in ("closed_loop", "closed_loop_attack"))
        clean = _mean(r, NEW, "original") / _mean(r, "original", "original")
        print(f"| {point} | {seed} | {_mean(r, 'original', 'closed_loop'):.4g} / {cl:.4g} | "
              f"{_mean(r, 'original', 'closed_loop_attack'):.4g} / {cla:.4g} | {cl + cla:.4g} | {clean:.3f} |")
        rows.setdefault(point, []).append((cl + cla, clean))
    print()
    print("| point | mean score | mean open-loop clean / Original's | within 10 % |")
    print("|---|---|---|---|")
    best = None
    for point, v in rows.items():
        score, clean = np.mean([a for a, _ in v]), np.mean([b for _, b in v])
        print(f"| {point} | {score:.5g} | {clean:.3f} | {'yes' if clean <= 1.1 else 'no'} |")
        if clean <= 1.1 and (best is None or score < best[1]):
            best = (point, score)
    print(f"\nchosen: {best[0] if best else 'none'}")


if __name__ == "__main__":
    {"dev": dev, "seeds": seeds, "dev-closed-loop": dev_closed_loop}[sys.argv[1]](Path(sys.argv[2]))
