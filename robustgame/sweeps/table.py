"""Every finished run's numbers as one table: ``DIR/runs.csv``, one row per run × scheme × condition.

Columns, in this order:

* ``point``: the point's folder name under ``DIR/runs/``;
* one column per grid or sampled key (``game.lambda_f``, ...), the run's value (a list or
  mapping value as JSON text in the CSV);
* ``seed``, ``scheme``, ``role`` (``baseline``, ``robust`` or ``reference``), ``condition``;
* ``mean``, ``ci_low``, ``ci_high``, ``ci_method`` (the run's ``evaluation.ci``), ``n`` (test
  examples): the run's mean per-sample cost and its 95 % interval;
* on a baseline's rows, its comparison with the run's headline robust scheme (``robust_scheme``):
  ``improvement_pct`` = 100·(baseline − robust)/|baseline| of the means, its paired interval
  ``improvement_ci_low``/``improvement_ci_high`` (where the run has one), ``mean_diff`` =
  mean(robust − baseline), ``t_p`` (paired t-test) and ``wilcoxon_p``; empty elsewhere;
* ``run_s``: the run's wall time (``timing_s.total``); ``run_dir``: its folder, relative to ``DIR``.

:func:`robustgame.analysis.load_sweep` returns the same rows (with typed values) and
:func:`robustgame.analysis.load_sweep_frame` a pandas DataFrame of them.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any, Iterable, Mapping

from robustgame.atomic_io import atomic_write_text
from robustgame.results.report import robust_order, scheme_roles
from robustgame.schemes.base import BASELINE
from robustgame.runner.rundir import RunDir

__all__ = ["RUNS_CSV", "run_rows", "rows_to_csv", "write_runs_csv", "combined_table", "COLUMNS"]

RUNS_CSV = "runs.csv"
#: The columns after the point's keys (see the module docstring).
COLUMNS = ("seed", "scheme", "role", "condition", "mean", "ci_low", "ci_high", "ci_method", "n", "robust_scheme",
           "improvement_pct", "improvement_ci_low", "improvement_ci_high", "mean_diff", "t_p", "wilcoxon_p", "run_s",
           "run_dir")


def _finished(run) -> dict[str, Any] | None:
    rd = RunDir(run.out_dir)
    try:
        return rd.read_results() if rd.state(run.config) == "finished" else None
    except Exception:  # another sweep's run in the folder, a corrupt file: the summary reports it
        return None


def _keys(plan) -> list[str]:
    return list(plan.grid) + [k for k in (getattr(plan, "sample", None) or {}) if k not in plan.grid]


def run_rows(plan) -> list[dict[str, Any]]:
    """The rows of ``plan``'s finished runs (runs in the plan's order, then schemes and
    conditions in the run's order); :func:`combined_table` puts several sweeps' together."""
    keys = _keys(plan)
    rows: list[dict[str, Any]] = []
    for run in plan.runs:
        res = _finished(run)
        if res is None:
            continue
        schemes = res["schemes"]
        roles = scheme_roles(schemes, res.get("roles"))
        headline = next(iter(robust_order(schemes, roles)), None)
        comps = ((res.get("comparisons") or {}).get(headline) or {}) if headline else {}
        method = (res.get("config", {}).get("evaluation") or {}).get("ci", "t")
        total = (res.get("timing_s") or {}).get("total")
        for s, by_cond in schemes.items():
            for c, e in by_cond.items():
                row: dict[str, Any] = {"point": run.point}
                row.update({k: run.values.get(k) for k in keys})
                ci = e.get("ci95") or [None, None]
                row.update(seed=run.seed, scheme=s, role=roles.get(s), condition=c, mean=e.get("mean"),
                           ci_low=ci[0], ci_high=ci[1], ci_method=method, n=len(e.get("per_sample") or []))
                comp = (comps.get(s) or {}).get(c) if roles.get(s) == BASELINE else None
                if comp is None and roles.get(s) == BASELINE and headline:  # a results.json before "comparisons"
                    imp = (res.get("improvement_pct") or {}).get(s, {}).get(c)
                    comp = None if imp is None else {"improvement_pct": imp,
                                                     "wilcoxon_p": (res.get("wilcoxon_p") or {}).get(s, {}).get(c)}
                comp = comp or {}
                ici = comp.get("improvement_pct_ci95") or [None, None]
                row.update(robust_scheme=headline if comp else None, improvement_pct=comp.get("improvement_pct"),
                           improvement_ci_low=ici[0], improvement_ci_high=ici[1], mean_diff=comp.get("mean_diff"),
                           t_p=comp.get("t_p"), wilcoxon_p=comp.get("wilcoxon_p"), run_s=total,
                           run_dir=str(Path(run.out_dir).relative_to(plan.out)))
                rows.append(row)
    return rows


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    if isinstance(v, float):
        return repr(v)  # every digit: the CSV reads back the same float
    return v


def rows_to_csv(rows: Iterable[Mapping[str, Any]], columns: list[str] | None = None) -> str:
    """CSV text of ``rows`` (columns: ``columns``, else those of the rows in first-seen order)."""
    rows = list(rows)
    if columns is None:
        columns = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(k)) for k in columns])
    return buf.getvalue()


def header(plan, extra: Iterable[str] = ()) -> list[str]:
    """The columns of ``plan``'s table, also when no run has finished."""
    return [*extra, "point", *_keys(plan), *COLUMNS]


def write_runs_csv(plan, path: str | Path | None = None, rows: list[dict[str, Any]] | None = None) -> Path:
    """Write ``plan``'s :func:`run_rows` (``rows``, when the caller has them already) to ``path``
    (default ``plan.out/runs.csv``)."""
    path = Path(path) if path is not None else Path(plan.out) / RUNS_CSV
    atomic_write_text(path, rows_to_csv(run_rows(plan) if rows is None else rows, header(plan)))
    return path


def combined_table(plans, rows: list[list[dict[str, Any]]] | None = None) -> tuple[list[dict[str, Any]], list[str]]:
    """The rows and columns of several sweeps read together (``plan_sweeps``' group folder): a
    ``sweep`` column (the sweep's folder name) first, then each plan's :func:`run_rows`
    (``rows``: those already read, one list per plan, in ``plans``' order)."""
    rows = [run_rows(p) for p in plans] if rows is None else rows
    out = [{"sweep": Path(p.out).name, **row} for p, plan_rows in zip(plans, rows) for row in plan_rows]
    return out, list(dict.fromkeys(c for p in plans for c in header(p, ["sweep"])))
