"""Views of a finished run's table for ``robustgame show``: one condition, or a narrow layout.

:func:`select_conditions` keeps some conditions of a ``results.json`` (every per-condition
entry: means, comparisons, headroom), so that :func:`robustgame.results.report.format_table`
prints only those; :func:`format_compact` prints one row per scheme and condition, so that no
row is wider than :data:`COMPACT_WIDTH` characters however many conditions a run has.
"""

from __future__ import annotations

import copy
import difflib
import math
from typing import Any, Mapping, Sequence

from robustgame.errors import InvalidInputError

__all__ = ["select_conditions", "format_compact", "COMPACT_WIDTH"]

#: the widest row :func:`format_compact` writes
COMPACT_WIDTH = 120


def _conditions(results: Mapping[str, Any]) -> list[str]:
    schemes = results.get("schemes") or {}
    return list(next(iter(schemes.values()))) if schemes else []


def check_condition_names(names: Sequence[str], have: Sequence[str], what: str) -> None:
    """Raise a named error for the first of ``names`` not among ``have`` (``what``: "the run",
    "the sweep"), suggesting the close one and listing them all."""
    for name in names:
        if name not in have:
            close = difflib.get_close_matches(name, have, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise InvalidInputError(f"{what} has no condition {name!r}{hint}; its conditions: {', '.join(have)}")


def select_conditions(results: Mapping[str, Any], names: Sequence[str]) -> dict[str, Any]:
    """A copy of ``results`` with only the conditions ``names`` (in that order) wherever
    results are kept per condition.

    Raises:
        InvalidInputError: a name the run has no results for (with the close ones and the list).
    """
    check_condition_names(names, _conditions(results), "the run")
    out = copy.deepcopy(dict(results))

    def keep(by_cond: Any) -> Any:
        return {c: by_cond[c] for c in names if c in by_cond} if isinstance(by_cond, Mapping) else by_cond

    out["schemes"] = {s: keep(row) for s, row in out["schemes"].items()}
    for key in ("improvement_pct", "improvement_pct_ci95", "wilcoxon_p", "headroom"):
        if isinstance(out.get(key), Mapping):
            out[key] = {s: keep(row) for s, row in out[key].items()}
    if isinstance(out.get("comparisons"), Mapping):
        out["comparisons"] = {r: {b: keep(row) for b, row in by_base.items()}
                              for r, by_base in out["comparisons"].items()}
    return out


def _fmt(x: Any) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:.3e}" if x != 0 and (abs(x) >= 1e4 or abs(x) < 1e-3) else f"{x:.4g}"


def _fmt_p(p: Any) -> str:
    return "n/a" if p is None else (f"{p:.2e}" if p < 1e-3 else f"{p:.3f}")


def _cut(text: str, width: int) -> str:
    return text if len(text) <= width else text[: width - 1] + "…"


def format_compact(results: Mapping[str, Any]) -> str:
    """Markdown, narrow: a row per condition and scheme (mean, 95 % interval), then a row per
    condition and robust-baseline pair (improvement of the mean with its paired interval, where
    the results have one; paired Wilcoxon p)."""
    from robustgame.results.figures import condition_label, scheme_styles
    from robustgame.results.report import fmt_improvement

    schemes = results["schemes"]
    labels = {s: lab for s, (lab, _) in scheme_styles(schemes).items()}
    cfg = results.get("config", {})
    lines = [_cut(f"## {cfg.get('name', 'experiment')}: overall cost (mean, 95 % CI; lower is better)",
                  COMPACT_WIDTH), "", "| condition | n | scheme | mean | 95 % CI |", "|---|---|---|---|---|"]
    for c in _conditions(results):
        for s, row in schemes.items():
            e = row[c]
            lines.append(f"| {_cut(condition_label(c), 30)} | {len(e.get('per_sample', []))} | {_cut(labels[s], 30)} | "
                         f"{_fmt(e['mean'])} | [{_fmt(e['ci95'][0])}, {_fmt(e['ci95'][1])}] |")
    comps = results.get("comparisons") or {}
    if any(comps.values()):
        lines += ["", "| condition | robust vs baseline | improvement [95 % CI] | Wilcoxon p |", "|---|---|---|---|"]
        for c in _conditions(results):
            for r, by_base in comps.items():
                for b, row in by_base.items():
                    if c in row:
                        pair = _cut(f"{labels.get(r, r)} vs {labels.get(b, b)}", 50)
                        lines.append(f"| {_cut(condition_label(c), 30)} | {pair} | "
                                     f"{fmt_improvement(row[c])} | {_fmt_p(row[c]['wilcoxon_p'])} |")
    return "\n".join(_cut(line, COMPACT_WIDTH) for line in lines) + "\n"
