"""Statistics across the runs of a sweep: ``summary.json``, ``summary.md``, ``sensitivity.png``.

For each point (a grid point, or a point drawn from the random search space: both are
summarised alike), over the seeds whose run finished:

* every scheme × condition: the mean over seeds of the runs' mean costs, with a Student-t
  95 % interval across seeds (the seed-to-seed spread: data, initialisation and training all
  change with the seed), and the per-seed means;
* Robust against each baseline on each condition: the improvement of the across-seed means,
  100·(baseline − robust)/|baseline|; the share of seeds where Robust's mean is lower *and* the
  run's own test of means (the paired t-test of the mean difference over test examples,
  ``comparisons[...]["t_p"]``, design §7.5) is below ``alpha`` (``significant_share``), with the
  same count by the run's paired Wilcoxon p beside it (``significant_share_wilcoxon``); a run
  whose results.json predates the test of means counts by its Wilcoxon p, and the count says
  so (``test``); and a test across seeds, the paired Wilcoxon signed-rank test on the per-seed
  means. With n seeds the exact two-sided test cannot give p below 2/2ⁿ (0.0625 for 5 seeds,
  0.031 for 6), so with fewer than 6 seeds no across-seed test can reach p < 0.05; the
  summary gives that floor next to every p and flags such tests as underpowered; beside it,
  the stratified signed-rank test over the per-sample costs of all seeds (``pooled_over_seeds``,
  :func:`~robustgame.results.stats.stratified_wilcoxon_p`), which pools the per-example evidence
  of these seeds' models.

Runs that failed are listed with their error; every number says how many seeds it rests on.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from robustgame.atomic_io import atomic_write_json, atomic_write_text
from robustgame.errors import TooFewSamplesWarning
from robustgame.plain import json_safe as _json_safe
from robustgame.results import stats
from robustgame.results.report import robust_order, scheme_roles
from robustgame.schemes.base import BASELINE
from robustgame.runner.rundir import RunDir

__all__ = ["summarize", "write_summary", "format_summary", "format_summary_compact", "plot_sensitivity", "plot_sampled",
           "min_attainable_p"]


def min_attainable_p(n: int, alternative: str = "two-sided") -> float:
    """The smallest p the exact Wilcoxon signed-rank test can give with ``n`` pairs:
    every difference of one sign, 1/2ⁿ one-sided, twice that two-sided."""
    if n < 1:
        return 1.0
    p = 0.5 ** n
    return min(1.0, 2 * p) if alternative == "two-sided" else p


def _load_run(run) -> tuple[str, Any]:
    rd = RunDir(run.out_dir)
    try:
        state = rd.state(run.config)
    except Exception as exc:  # another sweep's run in this folder: reported, not summarised
        return "failed", f"{type(exc).__name__}: {exc}"
    if state == "finished":
        return "finished", rd.read_results()
    if state == "failed":
        text = (rd / rd.ERROR).read_text(errors="replace").strip()
        return "failed", text.splitlines()[0] if text else "failed (no message)"
    return "missing", None


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _point_summary(values, rows: list[tuple[int, dict]], alpha: float, alternative: str) -> dict[str, Any]:
    seeds = [s for s, _ in rows]
    res = [r for _, r in rows]
    out: dict[str, Any] = {"values": dict(values), "seeds": seeds, "n_seeds": len(seeds)}
    if not res:
        return out
    schemes = list(res[0]["schemes"])
    conds = list(next(iter(res[0]["schemes"].values())))
    table: dict[str, dict[str, Any]] = {}
    for s in schemes:
        table[s] = {}
        for c in conds:
            per_seed = [float(r["schemes"][s][c]["mean"]) for r in res]
            m, (lo, hi) = stats.mean_ci(per_seed, "t")
            table[s][c] = {"mean": m, "ci95": [lo, hi], "per_seed": per_seed}
    out["schemes"] = table
    roles = scheme_roles(table, res[0].get("roles"))  # results.json says; older ones: the built-in schemes'
    baselines = [b for b in table if roles.get(b) == BASELINE]
    by_robust = {r: _robust_vs_baselines(r, baselines, table, res, conds, alpha, alternative)
                 for r in robust_order(table, roles)}
    out["robust_schemes"] = by_robust
    if by_robust:  # the headline robust scheme's comparisons also at the top level, as before
        out.update(next(iter(by_robust.values())))
    nash = [d.get("is_local_nash") for r in res for d in (r.get("diagnostics") or {}).values() if isinstance(d, dict)
            and "is_local_nash" in d]
    known = [bool(v) for v in nash if isinstance(v, bool)]
    out["local_nash"] = {"count": int(sum(known)), "n": len(known)}
    return out


def _run_p(r: Mapping[str, Any], robust: str, b: str, c: str, key: str = "wilcoxon_p") -> float | None:
    """A run's own p of ``robust`` vs ``b`` on ``c``: its paired Wilcoxon p, or (``key="t_p"``)
    its paired t-test of the mean difference (``None`` where the run has none)."""
    comp = (r.get("comparisons") or {}).get(robust)
    return None if comp is None else comp[b][c].get(key)


def _per_sample(r: Mapping[str, Any], scheme: str, c: str) -> list[float] | None:
    entry = r["schemes"][scheme][c]
    return entry.get("per_sample") if isinstance(entry, Mapping) else None


def _robust_vs_baselines(robust: str, baselines: list[str], table, res, conds, alpha: float, alternative: str
                         ) -> dict[str, Any]:
    imp, imp_seed, p_seed, t_seed, share, share_w, across, pooled = {}, {}, {}, {}, {}, {}, {}, {}
    floor = min_attainable_p(len(res), alternative)
    for b in baselines:
        imp[b], imp_seed[b], p_seed[b], t_seed[b], share[b], share_w[b], across[b], pooled[b] = (
            {}, {}, {}, {}, {}, {}, {}, {})
        for c in conds:
            rm, bm = table[robust][c]["per_seed"], table[b][c]["per_seed"]
            imp[b][c] = _finite_or_none(stats.improvement_pct(table[robust][c]["mean"], table[b][c]["mean"]))
            imp_seed[b][c] = [_finite_or_none(stats.improvement_pct(r, q)) for r, q in zip(rm, bm)]
            pvals = [_run_p(r, robust, b, c) for r in res]
            tvals = [_run_p(r, robust, b, c, "t_p") for r in res]
            p_seed[b][c] = [_finite_or_none(p) for p in pvals]
            t_seed[b][c] = [_finite_or_none(p) for p in tvals]
            old = any(t is None and p is not None for t, p in zip(tvals, pvals))
            used = [p if t is None else t for t, p in zip(tvals, pvals)]  # an older run: its Wilcoxon p
            wins = [bool(r_ < q_ and p is not None and p < alpha) for r_, q_, p in zip(rm, bm, used)]
            share[b][c] = {"share": sum(wins) / len(wins), "count": int(sum(wins)), "n": len(wins),
                           "test": stats.MEAN_TEST + (" (Wilcoxon for runs without it)" if old else "")}
            wins_w = [bool(r_ < q_ and p is not None and p < alpha) for r_, q_, p in zip(rm, bm, pvals)]
            share_w[b][c] = {"share": sum(wins_w) / len(wins_w), "count": int(sum(wins_w)), "n": len(wins_w)}
            p = stats.wilcoxon_p(rm, bm, alternative) if len(res) >= 2 else None
            across[b][c] = {"p": p, "n": len(res), "min_attainable_p": floor, "underpowered": floor >= alpha,
                            "robust_lower_in": int(sum(r_ < q_ for r_, q_ in zip(rm, bm)))}
            strata = [(_per_sample(r, robust, c), _per_sample(r, b, c)) for r in res]
            if strata and all(x is not None and y is not None and len(x) == len(y) for x, y in strata):
                pooled[b][c] = stats.stratified_wilcoxon_p(strata, alternative)
            else:  # a run without per-sample costs (or unpaired ones): no pooled test
                pooled[b][c] = None
    return {"improvement_pct": imp, "improvement_pct_per_seed": imp_seed, "wilcoxon_p_per_seed": p_seed,
            "t_p_per_seed": t_seed, "significant_share": share, "significant_share_wilcoxon": share_w,
            "across_seeds": across, "pooled_over_seeds": pooled}


def summarize(plan, alpha: float = 0.05) -> dict[str, Any]:
    """The summary of ``plan``'s runs as they are on disk (see the module docstring)."""
    base = plan.base_config
    alternative = base.get("evaluation", {}).get("alternative", "two-sided")
    by_point: dict[str, list[tuple[int, dict]]] = {p: [] for p, _ in plan.points}
    failed, missing = [], []
    run_seconds = 0.0
    for run in plan.runs:
        status, payload = _load_run(run)
        if status == "finished":
            by_point[run.point].append((run.seed, payload))
            run_seconds += float(payload.get("timing_s", {}).get("total", 0.0) or 0.0)
        elif status == "failed":
            failed.append({"point": run.point, "seed": run.seed, "error": payload,
                           "dir": str(run.out_dir.relative_to(plan.out))})
        else:
            missing.append({"point": run.point, "seed": run.seed})
    points = []
    for name, values in plan.points:
        with warnings.catch_warnings():
            # every number of the summary says how many seeds it rests on, and each across-seed
            # test carries its attainable floor and an "underpowered" flag: no warning on top
            warnings.simplefilter("ignore", TooFewSamplesWarning)
            ps = _point_summary(values, by_point[name], alpha, alternative)
        ps["point"] = name
        ps["failed_seeds"] = [f["seed"] for f in failed if f["point"] == name]
        points.append(ps)
    n_fin = sum(len(v) for v in by_point.values())
    return {
        "name": base.get("name"), "config_path": plan.config_path, "overrides": list(plan.overrides),
        "grid": plan.grid, **_space(plan), "seeds": list(plan.seeds), "alpha": alpha, "alternative": alternative,
        "n_runs": len(plan.runs), "n_finished": n_fin, "n_failed": len(failed), "n_missing": len(missing),
        "failed": failed, "missing": missing, "run_seconds_total": run_seconds, "points": points,
        "base_config": getattr(plan, "base", None) or None,  # what ran, even if the file changes later
    }


def _space(plan) -> dict[str, Any]:
    """The random search of ``plan`` as the summary records it (nothing for a grid-only sweep)."""
    sample = getattr(plan, "sample", None)
    if not sample:
        return {}
    return {"sample": dict(sample), "num_samples": plan.num_samples, "search_seed": plan.search_seed,
            "n_sampled": len(plan.sampled)}


def _space_text(summary: Mapping[str, Any]) -> str:
    """``; sampled: `k` ~ loguniform(0.1, 10) (8 points drawn with search seed 0)``, or ''."""
    sample = summary.get("sample")
    if not sample:
        return ""
    drawn, kept = summary.get("num_samples"), summary.get("n_sampled")
    return ("; sampled: " + "; ".join(f"`{k}` ~ {v}" for k, v in sample.items())
            + f" ({kept} point{'s' if kept != 1 else ''} drawn with search seed {summary.get('search_seed')}"
            + (f", {drawn - kept} repeats dropped" if drawn and kept is not None and drawn > kept else "") + ")")


# -- writing ---------------------------------------------------------------------------------------
def _fmt(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    if x != 0 and (abs(x) >= 1e4 or abs(x) < 1e-3):
        return f"{x:.3e}"
    return f"{x:.4g}"


def _fmt_p(p: float | None) -> str:
    if p is None:
        return "n/a"
    if p < 1e-300:  # the normal tail underflows (the pooled test over thousands of examples)
        return "< 1e-300"
    return f"{p:.2e}" if p < 1e-3 else f"{p:.3f}"


def _label(values: Mapping[str, Any]) -> str:
    return ", ".join(f"{k.split('.')[-1]}={v}" for k, v in values.items()) or "(base)"


def format_summary(summary: Mapping[str, Any]) -> str:
    """``summary.md``: headline comparisons per grid point, then every scheme's means."""
    from robustgame.results.figures import condition_label, scheme_styles

    def label(s: str) -> str:
        return scheme_styles([s])[s][0]

    a = summary["alpha"]
    kind = "points" if summary.get("sample") else "grid points"
    lines = [f"## Sweep of {summary.get('name') or 'experiment'}: {len(summary['points'])} {kind} × "
             f"{len(summary['seeds'])} seeds", ""]
    lines.append(f"Configuration: `{summary.get('config_path')}`"
                 + (f" with `{' '.join(summary['overrides'])}`" if summary["overrides"] else "") + "; grid: "
                 + ("; ".join(f"`{k}` ∈ {v}" for k, v in summary["grid"].items()) or "none") + _space_text(summary)
                 + f"; seeds {summary['seeds']}.")
    lines.append("")
    lines.append(f"**Rests on {summary['n_finished']} of {summary['n_runs']} runs** "
                 f"({summary['n_failed']} failed, {summary['n_missing']} not finished). "
                 f"Total compute of the finished runs: {summary['run_seconds_total']:.0f} s.")
    calls = summary.get("calls") or []
    if calls:
        lines[-1] += (f" Wall time: {summary['wall_s_total']:.0f} s in {len(calls)} `robustgame sweep` "
                      f"call{'s' if len(calls) > 1 else ''} that ran runs ("
                      + "; ".join(_call_text(c) for c in calls) + ").")
    pts = [p for p in summary["points"] if p.get("n_seeds")]
    if pts:
        n_min = min(p["n_seeds"] for p in pts)
        floor = min_attainable_p(n_min, summary["alternative"])
        lines += ["", f"Each cell: improvement of Robust's across-seed mean cost over the baseline's, "
                      f"100·(baseline − robust)/|baseline|; *sig* = seeds where Robust's mean is lower and the run's "
                      f"test of means ({stats.MEAN_TEST}, over test examples, {summary['alternative']}) gives p < {a}, "
                      f"the verdict's test; *sig W* = the same count by the run's paired Wilcoxon p; *p* = paired Wilcoxon "
                      f"signed-rank test across seeds on the per-seed means; *pooled* = the stratified signed-rank test "
                      f"over every test example of every seed (ranks within each seed): whether Robust's costs are "
                      f"lower or higher by its statistic, and its p; it asks whether these seeds' Robust models beat "
                      f"the baseline's across examples, not whether a new seed would."]
        if floor >= a:
            lines += ["", f"With {n_min} seeds the across-seed test is underpowered: the smallest p it can give is "
                          f"{floor:.3g} (every seed on one side), so it cannot reach p < {a}; read the per-seed "
                          f"shares, or sweep ≥ 6 seeds (floor 0.031) — ≥ 8 for a test with real power."]
        conds = list(next(iter(pts[0]["schemes"].values())))
        robusts = list(dict.fromkeys(r for p in pts for r in (p.get("robust_schemes") or {})))
        for r in robusts:
            rname = label(r)
            lines += ["", f"| grid point | {rname} vs | " + " | ".join(condition_label(c) for c in conds)
                      + " |", "|---|---" + "|---" * len(conds) + "|"]
            for p in pts:
                q = (p.get("robust_schemes") or {}).get(r)
                if q is None:
                    continue
                for b in q["improvement_pct"]:
                    cells = []
                    for c in conds:
                        sh, ac = q["significant_share"][b][c], q["across_seeds"][b][c]
                        sw = (q.get("significant_share_wilcoxon") or {}).get(b, {}).get(c)
                        po = (q.get("pooled_over_seeds") or {}).get(b, {}).get(c)
                        cells.append(f"{_fmt(q['improvement_pct'][b][c])} % · sig {sh['count']}/{sh['n']} · "
                                     + ("" if sw is None else f"sig W {sw['count']}/{sw['n']} · ") +
                                     f"p {_fmt_p(ac['p'])}" + ("" if po is None else
                                                               f" · pooled {'lower' if po['z'] < 0 else 'higher'}, "
                                                               f"p {_fmt_p(po['p'])}"))
                    lines.append(f"| {_label(p['values'])} (n={p['n_seeds']}) | {label(b)} | "
                                 + " | ".join(cells) + " |")
        lines += ["", "Mean over seeds of each run's mean per-sample cost, with the 95 % Student-t interval across "
                      "seeds (lower is better):", "",
                  "| grid point | scheme | " + " | ".join(condition_label(c) for c in conds) + " |",
                  "|---|---" + "|---" * len(conds) + "|"]
        for p in pts:
            for s, row in p["schemes"].items():
                cells = [f"{_fmt(row[c]['mean'])} [{_fmt(row[c]['ci95'][0])}, {_fmt(row[c]['ci95'][1])}]"
                         for c in conds]
                lines.append(f"| {_label(p['values'])} | {label(s)} | " + " | ".join(cells) + " |")
        lines += _per_seed_lines(pts, conds, a, label)
        nash = [(p, p["local_nash"]) for p in pts if p["local_nash"]["n"]]
        if nash:
            lines += ["", "Equilibrium check (runs whose final Robust parameters pass as a local Nash point): "
                      + "; ".join(f"{_label(p['values'])}: {ln['count']}/{ln['n']}" for p, ln in nash) + "."]
    if summary["failed"]:
        lines += ["", f"Failed runs ({summary['n_failed']}; tracebacks in each folder's error.txt):", ""]
        lines += [f"- `{f['dir']}`: {f['error']}" for f in summary["failed"]]
    if summary["missing"]:
        lines += ["", "Not finished (start the same sweep again to run them): "
                  + ", ".join(f"{m['point']}/seed{m['seed']}" for m in summary["missing"])]
    return "\n".join(lines) + "\n"


def format_summary_compact(summary: Mapping[str, Any], width: int = 120) -> str:
    """A narrow ``summary.md``: one row per point, robust-baseline pair and condition (the
    improvement of the across-seed means, the significant seeds by the runs' test of means, the
    across-seed p), then one per point, scheme and condition (the mean over seeds and its
    interval); no row wider than ``width`` characters."""
    from robustgame.results.figures import condition_label, scheme_styles

    def label(s: str) -> str:
        return scheme_styles([s])[s][0]

    def cut(text: str) -> str:
        return text if len(text) <= width else text[: width - 1] + "…"

    kind = "points" if summary.get("sample") else "grid points"
    lines = [f"## Sweep of {summary.get('name') or 'experiment'}: {len(summary['points'])} {kind} × "
             f"{len(summary['seeds'])} seeds; {summary['n_finished']} of {summary['n_runs']} runs finished "
             f"({summary['n_failed']} failed)", ""]
    pts = [p for p in summary["points"] if p.get("n_seeds")]
    if pts:
        lines += [f"sig = seeds with Robust's mean lower and the run's t-test p < {summary['alpha']}; "
                  f"p = Wilcoxon across seeds.", "",
                  "| point | robust vs baseline | condition | improvement | sig | p |", "|---|---|---|---|---|---|"]
        for p in pts:
            for r, q in (p.get("robust_schemes") or {}).items():
                for b, by_cond in q["improvement_pct"].items():
                    for c, imp in by_cond.items():
                        sh, ac = q["significant_share"][b][c], q["across_seeds"][b][c]
                        lines.append(f"| {_label(p['values'])[:40]} (n={p['n_seeds']}) | {label(r)[:20]} vs "
                                     f"{label(b)[:20]} | {condition_label(c)[:24]} | {_fmt(imp)} % | "
                                     f"{sh['count']}/{sh['n']} | {_fmt_p(ac['p'])} |")
        lines += ["", "| point | scheme | condition | mean over seeds [95 % CI] |", "|---|---|---|---|"]
        for p in pts:
            for s, row in p["schemes"].items():
                for c, e in row.items():
                    lines.append(f"| {_label(p['values'])[:40]} | {label(s)[:24]} | {condition_label(c)[:24]} | "
                                 f"{_fmt(e['mean'])} [{_fmt(e['ci95'][0])}, {_fmt(e['ci95'][1])}] |")
    if summary["failed"]:
        lines += ["", "Failed runs: " + ", ".join(f"{f['point']}/seed{f['seed']}" for f in summary["failed"])]
    if summary["missing"]:
        lines += ["", "Not finished: " + ", ".join(f"{m['point']}/seed{m['seed']}" for m in summary["missing"])]
    return "\n".join(cut(line) for line in lines) + "\n"


def _per_seed_lines(pts, conds, alpha: float, label) -> list[str]:
    """Per grid point, robust scheme and baseline: every seed's improvement, its run's own paired
    t-test p of the mean difference and its paired Wilcoxon p, bold where the robust scheme's
    mean is lower and the t-test's p < ``alpha`` (the Wilcoxon p where a run has no t-test)."""
    from robustgame.results.figures import condition_label

    if not any(p.get("robust_schemes") for p in pts):
        return []
    lines = ["", "### Per seed", "",
             f"Each cell: the run's improvement of the mean, then its p-values over test examples: t = the paired "
             f"t-test of the mean difference (the verdict's test), W = paired Wilcoxon; bold: lower mean and t p < "
             f"{alpha}."]
    for p in pts:
        for r, q in (p.get("robust_schemes") or {}).items():
            for b, by_cond in q.get("wilcoxon_p_per_seed", {}).items():
                lines += ["", f"{label(r)} vs {label(b)}" + (f", {_label(p['values'])}" if p["values"] else "") + ":", "",
                          "| seed | " + " | ".join(condition_label(c) for c in conds) + " |",
                          "|---" + "|---" * len(conds) + "|"]
                for k, seed in enumerate(p["seeds"]):
                    cells = []
                    for c in conds:
                        imp, pv = q["improvement_pct_per_seed"][b][c][k], by_cond[c][k]
                        tv = ((q.get("t_p_per_seed") or {}).get(b, {}).get(c) or [None] * len(p["seeds"]))[k]
                        text = (f"{_fmt(imp)} % (W {_fmt_p(pv)})" if tv is None else
                                f"{_fmt(imp)} % (t {_fmt_p(tv)}, W {_fmt_p(pv)})")
                        decisive = pv if tv is None else tv
                        win = imp is not None and imp > 0 and decisive is not None and decisive < alpha
                        cells.append(f"**{text}**" if win else text)
                    lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    return lines


def _default_comparison(summary: Mapping[str, Any]) -> tuple[str | None, str | None]:
    """The baseline and condition the sensitivity map shows unless told: the last baseline of
    the runs (``schemes.run`` order; the paper's strongest, Random, in the shipped
    configurations) on the first shifted condition (:func:`~robustgame.conditions.base.first_shifted`,
    ``ood`` there), else the first condition."""
    from robustgame.conditions.base import first_shifted

    for p in summary["points"]:
        table = p.get("improvement_pct") or {}
        if table:
            baseline = list(table)[-1]
            conds = list(table[baseline])
            shifted = first_shifted(conds)
            return baseline, shifted[0] if shifted is not None else (conds[0] if conds else None)
    return None, None


def plot_sensitivity(summary: Mapping[str, Any], path: str | Path, baseline: str | None = None,
                     condition: str | None = None) -> bool:
    """Heat map of the headline robust scheme's improvement over ``baseline`` on ``condition``
    (defaults: :func:`_default_comparison`) over the first two grid keys with more than one
    value (rows: the first), each cell annotated with the share of significant seeds and of
    seeds where Robust's mean is lower; one panel per combination of any further keys. Returns
    whether a figure was written (it needs a swept key and at least one finished run). A sweep
    with a random search space gets :func:`plot_sampled` instead."""
    if summary.get("sample"):
        return plot_sampled(summary, path, baseline, condition)
    from robustgame.results.figures import _save, condition_label, scheme_styles
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    grid = summary["grid"]
    swept = [k for k, v in grid.items() if len(v) > 1] or list(grid)
    if not swept or not any(p.get("n_seeds") for p in summary["points"]):
        return False
    default_baseline, default_condition = _default_comparison(summary)
    baseline = baseline or default_baseline
    condition = condition or default_condition
    if baseline is None or condition is None:
        return False
    rows_key = swept[0]
    cols_key = swept[1] if len(swept) > 1 else None
    rest = [k for k in swept[2:]]
    rv = grid[rows_key]
    cv = grid[cols_key] if cols_key else [None]
    panels = [dict(zip(rest, combo)) for combo in _product([grid[k] for k in rest])]

    def cell(values_fixed):
        for p in summary["points"]:
            if all(p["values"].get(k) == v for k, v in values_fixed.items()) and p.get("n_seeds"):
                b = p.get("improvement_pct", {}).get(baseline, {})
                if condition in b:
                    return (b[condition], p["significant_share"][baseline][condition],
                            p["across_seeds"][baseline][condition]["robust_lower_in"])
        return None

    data = []
    for fixed in panels:
        m = np.full((len(rv), len(cv)), np.nan)
        notes = [["n/a"] * len(cv) for _ in rv]
        for i, r in enumerate(rv):
            for j, c in enumerate(cv):
                key = {rows_key: r, **({cols_key: c} if cols_key else {}), **fixed}
                got = cell(key)
                if got is not None and got[0] is not None:
                    m[i, j] = got[0]
                    n = got[1]["n"]
                    notes[i][j] = f"{got[0]:+.1f} %\nsig {got[1]['count']}/{n}\nlower {got[2]}/{n}"
        data.append((fixed, m, notes))
    finite = np.concatenate([d[1][np.isfinite(d[1])] for d in data])
    if finite.size == 0:
        return False
    lim = max(float(np.abs(finite).max()), 1e-9)
    norm = TwoSlopeNorm(vmin=-lim, vcenter=0.0, vmax=lim)
    fig, axes = plt.subplots(1, len(panels), figsize=(1.2 + 1.5 * len(cv) * len(panels), 1.0 + 1.1 * len(rv)),
                             squeeze=False)
    for ax, (fixed, m, notes) in zip(axes[0], data):
        im = ax.imshow(m, cmap="RdBu", norm=norm, origin="lower", aspect="auto")
        for i in range(len(rv)):
            for j in range(len(cv)):
                ax.text(j, i, notes[i][j], ha="center", va="center", fontsize=8,
                        color="white" if np.isfinite(m[i, j]) and abs(m[i, j]) > 0.6 * lim else "black")
        ax.set_yticks(range(len(rv)), [str(v) for v in rv])
        ax.set_ylabel(rows_key)
        ax.set_xticks(range(len(cv)), [str(v) for v in cv] if cols_key else [""])
        ax.set_xlabel(cols_key or "")
        if fixed:
            ax.set_title(", ".join(f"{k}={v}" for k, v in fixed.items()), fontsize=9)
    n_seeds = len(summary["seeds"])
    fig.suptitle(f"{summary.get('name') or ''}: Robust vs {scheme_styles([baseline])[baseline][0]} on "
                 f"{condition_label(condition)}, improvement of the mean over {n_seeds} seeds\n"
                 f"(blue: Robust better; lower = seeds where Robust's mean is lower; sig = of those, "
                 f"paired t-test p < {summary['alpha']})",
                 fontsize=9)
    fig.colorbar(im, ax=list(axes[0]), label="improvement %", shrink=0.9)
    _save(fig, path)
    return True


def plot_sampled(summary: Mapping[str, Any], path: str | Path, baseline: str | None = None,
                 condition: str | None = None) -> bool:
    """The sensitivity figure of a random search: one panel per searched or swept key, each
    finished point at its value (log axis for ``loguniform``) against the headline robust
    scheme's improvement over ``baseline`` on ``condition`` (defaults as for the heat map);
    filled where some seed is significant. Returns whether a figure was written."""
    from matplotlib.figure import Figure

    from robustgame.results.figures import _save, condition_label, scheme_styles

    default_baseline, default_condition = _default_comparison(summary)
    baseline, condition = baseline or default_baseline, condition or default_condition
    if baseline is None or condition is None:
        return False
    pts = []
    for p in summary["points"]:
        imp = (p.get("improvement_pct") or {}).get(baseline, {}).get(condition) if p.get("n_seeds") else None
        if imp is not None:
            pts.append((p["values"], imp, p["significant_share"][baseline][condition]["count"] > 0))
    keys = [k for k in list(summary.get("sample") or {}) + list(summary["grid"])
            if all(isinstance(v.get(k), (int, float)) and not isinstance(v.get(k), bool) for v, _, _ in pts)]
    if not pts or not keys:
        return False
    fig = Figure(figsize=(1.5 + 3.2 * min(len(keys), 3), 3.0 * ((len(keys) + 2) // 3)))
    for i, k in enumerate(keys):
        ax = fig.add_subplot((len(keys) + 2) // 3, min(len(keys), 3), i + 1)
        x = np.array([float(v[k]) for v, _, _ in pts])
        y = np.array([imp for _, imp, _ in pts])
        sig = np.array([s for _, _, s in pts])
        ax.scatter(x[sig], y[sig], color="tab:blue", label="a seed significant")
        ax.scatter(x[~sig], y[~sig], facecolors="none", edgecolors="tab:blue", label="none significant")
        ax.axhline(0.0, color="grey", lw=0.8)
        if str((summary.get("sample") or {}).get(k, "")).startswith("loguniform"):
            ax.set_xscale("log")
        ax.set_xlabel(k)
        ax.set_ylabel("improvement %")
        if i == 0:
            ax.legend(fontsize=7)
    fig.suptitle(f"{summary.get('name') or ''}: Robust vs {scheme_styles([baseline])[baseline][0]} on "
                 f"{condition_label(condition)}, improvement of the mean over {len(summary['seeds'])} seeds per point\n"
                 f"(filled: some seed's paired t-test p < {summary['alpha']} with Robust lower)", fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    return True


def _product(lists):
    import itertools

    return itertools.product(*lists) if lists else [()]


def _call_text(call: Mapping[str, Any]) -> str:
    text = f"{call['started_utc']}: {call['n_ran']} runs in {call['wall_s']:.0f} s"
    if call.get("shared_with"):  # one pool of workers for several sweeps: the wall time is theirs together
        others = len(call["shared_with"]) - 1
        text += (f" together with {others} other sweep{'s' if others > 1 else ''} in one pool of workers "
                 f"(this sweep's runs: {call['core_s']:.0f} s of run time)")
    return text


def write_summary(summary: dict[str, Any], out: str | Path) -> None:
    """``summary.json``, ``summary.md`` and (where there is something to map) ``sensitivity.png``."""
    out = Path(out)
    summary["figure"] = plot_sensitivity(summary, out / "sensitivity.png") and "sensitivity.png"
    atomic_write_json(out / "summary.json", _json_safe(summary))
    atomic_write_text(out / "summary.md", format_summary(summary))


