"""``results.json`` and ``table.md``: the numbers of a finished run, for scripts and people.

``results.json`` has this shape (scripts rely on it)::

    {"config": {...},
     "schemes": {SCHEME: {CONDITION: {"mean": float, "ci95": [lo, hi], "per_sample": [...]}}},
     "roles": {SCHEME: "baseline" | "robust" | "reference"},
     "improvement_pct": {BASELINE: {CONDITION: float}},      # the first robust scheme vs each baseline
     "improvement_pct_ci95": {BASELINE: {CONDITION: [lo, hi]}},  # its paired BCa bootstrap interval
     "wilcoxon_p": {BASELINE: {CONDITION: float}},
     "comparisons": {ROBUST_SCHEME: {BASELINE: {CONDITION: {"improvement_pct": float,
                     "improvement_pct_ci95": [lo, hi], "wilcoxon_p": float,
                     "mean_diff": float, "mean_diff_ci95": [lo, hi], "t_p": float, "test": str}}}},
                                                             # mean_diff = mean(robust − baseline); verdicts use t_p
     "condition_reports": {CONDITION: {...what it says of itself, e.g. an attack's objective and members}},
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
           "config_as_json", "fmt_improvement", "CI_NAMES"]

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
                roles: Mapping[str, str] | None = None, *, n_resamples: int = 10000, seed: int = 0
                ) -> dict[str, dict[str, dict[str, dict[str, Any]]]]:
    """Every robust scheme that ran against every baseline that ran (see :func:`compare`), in
    :func:`robust_order`: the first is the headline one. Each entry has the improvement of the
    mean with its paired BCa bootstrap interval (``improvement_pct_ci95``,
    :func:`~robustgame.results.stats.improvement_interval`), the Wilcoxon p, and the test of means
    (:func:`~robustgame.results.stats.paired_mean_test`: ``mean_diff`` = mean(robust − baseline),
    its paired bootstrap ``mean_diff_ci95``, and the paired t-test's ``t_p``), which is the test a
    verdict about mean cost uses (``test``). Both bootstraps draw ``n_resamples`` resamples
    seeded by ``seed`` (the same resamples)."""
    role = scheme_roles(schemes, roles)
    out = {}
    for r in robust_order(schemes, role):
        imp, pv = compare(schemes, alternative, r, role)
        out[r] = {}
        for b in imp:
            out[r][b] = {}
            for c in imp[b]:
                rs, bs = schemes[r][c]["per_sample"], schemes[b][c]["per_sample"]
                mt = stats.paired_mean_test(rs, bs, alternative, n_resamples=n_resamples, seed=seed)
                ci = stats.improvement_interval(rs, bs, n_resamples=n_resamples, seed=seed)
                out[r][b][c] = {"improvement_pct": imp[b][c], "improvement_pct_ci95": ci, "wilcoxon_p": pv[b][c], **mt,
                                "test": stats.MEAN_TEST}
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
                  headroom_ends: tuple[str | None, str | None] = (None, None), n_resamples: int = 10000,
                  seed: int = 0, **extra: Any) -> dict[str, Any]:
    """Assemble ``results.json`` (``config`` with ±inf written as ``"inf"``/``"-inf"``,
    non-finite numbers elsewhere as ``null``); ``roles``: each scheme's role; ``headroom_ends``:
    the schemes at the floor and the ceiling of the headroom scale; ``n_resamples``, ``seed``:
    the paired bootstrap of the mean differences; ``extra`` entries (``selection``,
    ``environment``, ``labels``, ``condition_reports``) are added as given."""
    comps = comparisons(schemes, alternative, roles, n_resamples=n_resamples, seed=seed)
    primary = comps[next(iter(comps))] if comps else {}  # the headline robust scheme (robust_order's first)
    imp = {b: {c: v["improvement_pct"] for c, v in row.items()} for b, row in primary.items()}
    imp_ci = {b: {c: v["improvement_pct_ci95"] for c, v in row.items()} for b, row in primary.items()}
    pv = {b: {c: v["wilcoxon_p"] for c, v in row.items()} for b, row in primary.items()}
    out = {"config": config_as_json(config), "schemes": schemes, "roles": scheme_roles(schemes, roles),
           "improvement_pct": imp, "improvement_pct_ci95": _finite(imp_ci), "wilcoxon_p": pv,
           "comparisons": _finite(comps), "headroom": _finite(headroom(schemes, *headroom_ends)),
           "diagnostics": _finite(diagnostics), "timing_s": timing}
    out.update({k: _finite(v) for k, v in extra.items()})
    return out


def _label(c: str) -> str:
    return condition_label(c)


#: How table.md names each ``evaluation.ci`` method.
CI_NAMES = {"t": "Student-t", "bootstrap": "percentile bootstrap", "bca": "BCa bootstrap"}


def fmt_improvement(v: Mapping[str, Any]) -> str:
    """``+12.34 % [+5.1, +19.8]``: the improvement and its paired interval (when the results have one)."""
    text = f"{v['improvement_pct']:+.2f} %" if v.get("improvement_pct") is not None else "n/a"
    ci = v.get("improvement_pct_ci95")
    if isinstance(ci, (list, tuple)) and len(ci) == 2:
        text += " [" + ", ".join("n/a" if x is None or not math.isfinite(x) else f"{x:+.3g}" for x in ci) + "]"
    return text


def _fmt_mean_test(v: Mapping[str, Any]) -> str:
    """``Δ −0.12 [−0.2, −0.05], t p = 0.003`` (the test of means), or '' for an older results.json."""
    if "t_p" not in v or v.get("mean_diff") is None:
        return ""
    lo, hi = (v.get("mean_diff_ci95") or [None, None])
    return f"; Δ {_fmt(v['mean_diff'])} [{_fmt(lo)}, {_fmt(hi)}], t p = {_fmt_p(v['t_p'])}"


def _report_lines(reports: Mapping[str, Any]) -> list[str]:
    """What each condition said about itself (``condition_reports``): its note, and per scheme
    how many samples each member of its ensemble won."""
    lines: list[str] = []
    for c, rep in (reports or {}).items():
        if not isinstance(rep, Mapping):
            continue
        if rep.get("note"):
            lines += ["", f"{_label(c)}: {rep['note']}" if not str(rep["note"]).startswith(_label(c)) else rep["note"]]
        wins = rep.get("wins") or {}
        members = list(dict.fromkeys(m for row in wins.values() for m in row))
        if wins and members:
            lines += ["", f"{_label(c)}: samples on which each member found the worst case (ties go to the member "
                          f"listed first){'; mean cost each member reached alone in brackets' if rep.get('member_mean') else ''}:",
                      "", "| scheme | " + " | ".join(members) + " |", "|---" * (len(members) + 1) + "|"]
            means = rep.get("member_mean") or {}
            for s, row in wins.items():
                cells = []
                for m in members:
                    text = str(row.get(m, "—"))
                    mean = (means.get(s) or {}).get(m)
                    cells.append(text + (f" ({_fmt(mean)})" if mean is not None else ""))
                lines.append(f"| {_scheme(s)} | " + " | ".join(cells) + " |")
    return lines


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
    method = cfg.get("evaluation", {}).get("ci", "t")
    lines.append("Mean per-sample overall cost (lower is better) with its 95 % confidence interval "
                 f"({CI_NAMES.get(method, method)}); n = test examples per condition.")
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
        has_mean = any("t_p" in v for row in by_base.values() for v in row.values())
        has_ci = any("improvement_pct_ci95" in v for row in by_base.values() for v in row.values())
        lines += ["", f"{_scheme(r)} against each baseline: improvement of the mean, 100·(baseline − {r})/baseline"
                      + (" [its 95 % paired BCa bootstrap interval]" if has_ci else "")
                      + f", and the paired Wilcoxon signed-rank p-value ({alt})"
                      + (f"; then the test of means a verdict about mean cost uses ({stats.MEAN_TEST}): Δ = mean of "
                         f"{r} − baseline over paired examples (negative: {r} lower) with its 95 % paired bootstrap "
                         f"interval, and the t-test's p ({alt})." if has_mean else "."), ""]
        lines += [f"| {_scheme(r)} vs | " + " | ".join(_label(c) for c in conds) + " |",
                  "|---" * (len(conds) + 1) + "|"]
        for b, row in by_base.items():
            cells = [f"{fmt_improvement(row[c])} (Wilcoxon p = {_fmt_p(row[c]['wilcoxon_p'])}"
                     f"{_fmt_mean_test(row[c])})" for c in conds]
            lines.append(f"| {_scheme(b)} | " + " | ".join(cells) + " |")
    lines += _report_lines(results.get("condition_reports") or {})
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

