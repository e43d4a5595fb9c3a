"""``results.json`` and ``table.md``: the numbers of a finished run, for scripts and people.

``results.json`` has this shape (scripts rely on it)::

    {"config": {...},
     "schemes": {SCHEME: {CONDITION: {"mean": float, "ci95": [lo, hi], "per_sample": [...]}}},
     "roles": {SCHEME: "baseline" | "robust" | "reference"},
     "improvement_pct": {BASELINE: {CONDITION: float}},      # the first robust scheme vs each baseline
     "wilcoxon_p": {BASELINE: {CONDITION: float}},
     "comparisons": {ROBUST_SCHEME: {BASELINE: {CONDITION: {"improvement_pct": float, "wilcoxon_p": float}}}},
     "headroom": {SCHEME: {CONDITION: float}},                # share of the Original-to-oracle gap closed
     "diagnostics": {SCHEME: {...its own report, e.g. an equilibrium check...}},
     "labels": {"schemes": {SCHEME: str}, "conditions": {CONDITION: str}},
     "selection": {SCHEME: {"best_step", "best_score", "stopped_at", "history"}},
     "environment": {...versions, git commit...},
     "timing_s": {...}}

CONDITION runs over the configured conditions, then the ``evaluation.extra`` sets by name.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

from robustgame.plain import json_safe as _finite
from robustgame.results import stats
from robustgame.schemes.base import BASELINE, REFERENCE, ROBUST
from robustgame.results.figures import condition_label, scheme_styles

__all__ = ["compare", "comparisons", "scheme_roles", "robust_order", "results_problem", "build_results", "format_table", "RESULT_KEYS",
           "config_as_json"]

#: The keys every complete ``results.json`` has.
RESULT_KEYS = ("config", "schemes", "improvement_pct", "wilcoxon_p", "diagnostics", "timing_s")


def config_as_json(obj: Any) -> Any:
    """A configuration as ``results.json`` stores it: JSON has no infinities, so ±inf (e.g. a
    missing bound) is written as the strings ``"inf"``/``"-inf"``."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, Mapping):
        return {k: config_as_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [config_as_json(v) for v in obj]
    return obj



def results_problem(results: Any) -> str | None:
    """What makes ``results`` (a parsed ``results.json``) unusable for a table, or ``None``:
    not a mapping; no ``schemes``; a scheme whose conditions are not those of the first; an
    entry without a finite-or-null ``mean``, a two-number ``ci95`` and a list ``per_sample``."""
    if not isinstance(results, dict):
        return f"it holds a {type(results).__name__}, not a mapping of results"
    schemes = results.get("schemes")
    if not isinstance(schemes, dict) or not schemes:
        return "it has no 'schemes' mapping (scheme -> condition -> numbers)"
    first = None
    for s, row in schemes.items():
        if not isinstance(row, dict) or not row:
            return f"scheme {s!r} has no conditions"
        if first is None:
            first = list(row)
        elif list(row) != first:
            return f"scheme {s!r} has conditions {list(row)}, the first scheme {first}"
        for c, entry in row.items():
            if not isinstance(entry, dict) or not {"mean", "ci95", "per_sample"} <= set(entry):
                return f"scheme {s!r} on {c!r} lacks mean, ci95 or per_sample"
            if not (isinstance(entry["ci95"], list) and len(entry["ci95"]) == 2
                    and isinstance(entry["per_sample"], list)):
                return f"scheme {s!r} on {c!r}: ci95 must be two numbers and per_sample a list"
    return None


def scheme_roles(schemes: Iterable[str], roles: Mapping[str, str] | None) -> dict[str, str]:
    """Each scheme's role, as ``roles`` (a results.json's) gives it; a scheme it does not name
    (or every scheme, without ``roles``) counts as a reference: compared with nothing."""
    roles = roles or {}
    return {s: roles.get(s, REFERENCE) for s in schemes}


def robust_order(schemes: Iterable[str], roles: Mapping[str, str]) -> list[str]:
    """The robust schemes of ``schemes``, in their order (``schemes.run``'s): the first is the
    one a run's headline comparison (``improvement_pct``) and a sweep's top-level numbers are about."""
    return [s for s in schemes if roles.get(s) == ROBUST]


def compare(schemes: Mapping[str, Mapping[str, Mapping[str, Any]]], alternative: str = "two-sided",
            robust: str | None = None, roles: Mapping[str, str] | None = None
            ) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    """Improvement % and paired Wilcoxon p-values (``robust`` first, so ``alternative="less"``
    means the robust scheme's costs are lower) of a robust scheme against each baseline run
    (default: the first of :func:`robust_order`; empty if none ran). ``roles`` gives each
    scheme's role."""
    role = scheme_roles(schemes, roles)
    if robust is None:
        robust = next(iter(robust_order(schemes, role)), None)
    imp: dict[str, dict[str, float]] = {}
    pv: dict[str, dict[str, float]] = {}
    if robust is None:
        return imp, pv
    for b in [b for b in schemes if role.get(b) == BASELINE]:
        imp[b], pv[b] = {}, {}
        for cond, r in schemes[robust].items():
            base = schemes[b][cond]
            imp[b][cond] = stats.improvement_pct(r["mean"], base["mean"])
            pv[b][cond] = stats.wilcoxon_p(r["per_sample"], base["per_sample"], alternative)
    return imp, pv


def comparisons(schemes: Mapping[str, Mapping[str, Mapping[str, Any]]], alternative: str = "two-sided",
                roles: Mapping[str, str] | None = None) -> dict[str, dict[str, dict[str, dict[str, float]]]]:
    """Every robust scheme that ran against every baseline that ran (see :func:`compare`), in
    :func:`robust_order`: the first is the headline one."""
    role = scheme_roles(schemes, roles)
    out = {}
    for r in robust_order(schemes, role):
        imp, pv = compare(schemes, alternative, r, role)
        out[r] = {b: {c: {"improvement_pct": imp[b][c], "wilcoxon_p": pv[b][c]} for c in imp[b]} for b in imp}
    return out


def headroom(schemes: Mapping[str, Mapping[str, Mapping[str, Any]]], floor: str | None, ceiling: str | None
             ) -> dict[str, dict[str, float]]:
    """Per scheme and condition, the share of the gap between the ``floor`` scheme (Original) and
    the ``ceiling`` one (the oracle) that it closes, (floor − scheme) / (floor − ceiling): 0 = as
    the floor, 1 = as the ceiling ({} without both; NaN where the ceiling is no better)."""
    if floor not in schemes or ceiling not in schemes:
        return {}
    out: dict[str, dict[str, float]] = {}
    for s, row in schemes.items():
        if s in (floor, ceiling):
            continue
        out[s] = {}
        for c, r in row.items():
            gap = schemes[floor][c]["mean"] - schemes[ceiling][c]["mean"]
            out[s][c] = (schemes[floor][c]["mean"] - r["mean"]) / gap if gap > 0 else float("nan")
    return out


def build_results(config: dict[str, Any], schemes: dict, diagnostics: dict, timing: dict,
                  alternative: str = "two-sided", roles: Mapping[str, str] | None = None,
                  headroom_ends: tuple[str | None, str | None] = (None, None), **extra: Any) -> dict[str, Any]:
    """Assemble ``results.json`` (``config`` with ±inf written as ``"inf"``/``"-inf"``,
    non-finite numbers elsewhere as ``null``); ``roles``: each scheme's role; ``headroom_ends``:
    the schemes at the floor and the ceiling of the headroom scale; ``extra`` entries
    (``selection``, ``environment``, ``labels``) are added as given."""
    comps = comparisons(schemes, alternative, roles)
    primary = comps[next(iter(comps))] if comps else {}  # the headline robust scheme (robust_order's first)
    imp = {b: {c: v["improvement_pct"] for c, v in row.items()} for b, row in primary.items()}
    pv = {b: {c: v["wilcoxon_p"] for c, v in row.items()} for b, row in primary.items()}
    out = {"config": config_as_json(config), "schemes": schemes, "roles": scheme_roles(schemes, roles),
           "improvement_pct": imp, "wilcoxon_p": pv,
           "comparisons": _finite(comps), "headroom": _finite(headroom(schemes, *headroom_ends)),
           "diagnostics": _finite(diagnostics), "timing_s": timing}
    out.update({k: _finite(v) for k, v in extra.items()})
    return out


def _label(c: str) -> str:
    return condition_label(c)


def _scheme(s: str) -> str:
    return scheme_styles([s])[s][0]


def _fmt(x: float) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    if x != 0 and (abs(x) >= 1e4 or abs(x) < 1e-3):
        return f"{x:.3e}"
    return f"{x:.4g}"


def _fmt_p(p: float) -> str:
    return "n/a" if p is None else (f"{p:.2e}" if p < 1e-3 else f"{p:.3f}")


def format_table(results: Mapping[str, Any]) -> str:
    """Markdown: the paper's Fig. 3 as a table, the comparisons, the equilibrium check, times."""
    schemes = results["schemes"]
    conds = list(next(iter(schemes.values())))
    cfg = results.get("config", {})
    lines = [f"## {cfg.get('name', 'experiment')}: overall cost per scheme and test condition", ""]
    lines.append("Mean per-sample overall cost (lower is better) with its 95 % confidence interval "
                 f"({'Student-t' if cfg.get('evaluation', {}).get('ci', 't') == 't' else 'percentile bootstrap'}); "
                 f"n = test examples per condition.")
    lines.append("")
    first = next(iter(schemes.values()))
    header = "| scheme | " + " | ".join(f"{_label(c)} (n={len(first[c]['per_sample'])})" for c in conds) + " |"
    lines += [header, "|---" * (len(conds) + 1) + "|"]
    comps = results.get("comparisons")
    if not comps:  # a results.json from before "comparisons": improvement_pct is its headline robust scheme's
        headline = next(iter(robust_order(schemes, scheme_roles(schemes, results.get("roles")))), None)
        imp = results.get("improvement_pct") or {}
        comps = {headline: {b: {c: {"improvement_pct": imp[b][c], "wilcoxon_p": results["wilcoxon_p"][b][c]}
                                for c in imp[b]} for b in imp}} if imp and headline is not None else {}
    robust = set(comps) | {s for s, r in (results.get("roles") or {}).items() if r == ROBUST}
    for s, row in schemes.items():
        cells = [f"{_fmt(row[c]['mean'])} [{_fmt(row[c]['ci95'][0])}, {_fmt(row[c]['ci95'][1])}]" for c in conds]
        name = _scheme(s)
        lines.append(f"| {'**' + name + '**' if s in robust else name} | " + " | ".join(cells) + " |")
    alt = cfg.get("evaluation", {}).get("alternative", "two-sided")
    for r, by_base in comps.items():
        if not by_base:
            continue
        lines += ["", f"{_scheme(r)} against each baseline: improvement of the mean, 100·(baseline − {r})/baseline, "
                      f"and the paired Wilcoxon signed-rank p-value ({alt}).", ""]
        lines += [f"| {_scheme(r)} vs | " + " | ".join(_label(c) for c in conds) + " |",
                  "|---" * (len(conds) + 1) + "|"]
        for b, row in by_base.items():
            cells = [f"{row[c]['improvement_pct']:+.2f} % (p = {_fmt_p(row[c]['wilcoxon_p'])})" for c in conds]
            lines.append(f"| {_scheme(b)} | " + " | ".join(cells) + " |")
    head = results.get("headroom") or {}
    if head:
        lines += ["", "Share of the Original-to-Oracle gap each scheme closes (1 = as good as the oracle trained "
                      "on the shifted distribution):", "",
                  "| scheme | " + " | ".join(_label(c) for c in conds) + " |", "|---" * (len(conds) + 1) + "|"]
        for s, row in head.items():
            lines.append(f"| {_scheme(s)} | " + " | ".join(_fmt(row.get(c)) for c in conds) + " |")
    diag = results.get("diagnostics") or {}
    if diag.get("skipped"):
        lines += ["", "Diagnostics (equilibrium checks): skipped (equilibrium.enabled is false)."]
    for s, eq in ({} if diag.get("skipped") else diag).items():
        lines += ["", f"Equilibrium check of {_scheme(s)}'s final point:", ""]
        for k in ("kind", "is_local_nash", "is_local_minimax", "verdict", "failed", "grad_norm_min", "grad_norm_max",
                  "hess_min_eig", "hess_max_eig", "n_samples", "error"):
            if k in eq:
                v = eq[k]
                lines.append(f"- {k}: {_fmt(v) if isinstance(v, float) else v}")
    t = results.get("timing_s") or {}
    if t:
        lines += ["", "Wall time (s): " + ", ".join(f"{k} {_fmt(v) if isinstance(v, float) else v}" for k, v in t.items())]
    return "\n".join(lines) + "\n"

