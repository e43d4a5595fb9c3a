"""``results.json`` and ``table.md``: the numbers of a finished run, for scripts and people.

``results.json`` has this shape (scripts rely on it)::

    {"config": {...},
     "schemes": {SCHEME: {CONDITION: {"mean": float, "ci95": [lo, hi], "per_sample": [...]}}},
     "improvement_pct": {BASELINE: {CONDITION: float}},      # robust (else robust_pgd) vs each baseline
     "wilcoxon_p": {BASELINE: {CONDITION: float}},
     "comparisons": {ROBUST_SCHEME: {BASELINE: {CONDITION: {"improvement_pct": float, "wilcoxon_p": float}}}},
     "headroom": {SCHEME: {CONDITION: float}},                # share of the Original-to-oracle gap closed
     "equilibrium": {...check_equilibrium report of robust...},
     "equilibrium_pgd": {...per-sample minimax report of robust_pgd...},
     "selection": {SCHEME: {"best_step", "best_score", "stopped_at", "history"}},
     "environment": {...versions, git commit...},
     "timing_s": {...}}

CONDITION runs over the configured conditions, then the ``evaluation.extra`` sets by name.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

from robustgame.results.figures import CONDITION_LABELS, scheme_styles
from robustgame.results import stats
from robustgame.runner.rundir import RESULT_KEYS, RunDir, config_as_json
from robustgame.runner.schemes import robust_order, scheme_roles

__all__ = ["compare", "comparisons", "scheme_roles", "build_results", "format_table", "load_results", "RESULT_KEYS"]


def compare(schemes: Mapping[str, Mapping[str, Mapping[str, Any]]], alternative: str = "two-sided",
            robust: str | None = None, roles: Mapping[str, str] | None = None
            ) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    """Improvement % and paired Wilcoxon p-values (``robust`` first, so ``alternative="less"``
    means the robust scheme's costs are lower) of a robust scheme against each baseline run
    (default: the first of :func:`~robustgame.runner.schemes.robust_order`, the built-in ones
    first; empty if none ran). ``roles`` gives each scheme's role (default: the built-in schemes')."""
    role = scheme_roles(schemes, roles)
    if robust is None:
        robust = next(iter(robust_order(schemes, role)), None)
    imp: dict[str, dict[str, float]] = {}
    pv: dict[str, dict[str, float]] = {}
    if robust is None:
        return imp, pv
    for b in [b for b in schemes if role.get(b) == "baseline"]:
        imp[b], pv[b] = {}, {}
        for cond, r in schemes[robust].items():
            base = schemes[b][cond]
            imp[b][cond] = stats.improvement_pct(r["mean"], base["mean"])
            pv[b][cond] = stats.wilcoxon_p(r["per_sample"], base["per_sample"], alternative)
    return imp, pv


def comparisons(schemes: Mapping[str, Mapping[str, Mapping[str, Any]]], alternative: str = "two-sided",
                roles: Mapping[str, str] | None = None) -> dict[str, dict[str, dict[str, dict[str, float]]]]:
    """Every robust scheme that ran against every baseline that ran (see :func:`compare`), in
    :func:`~robustgame.runner.schemes.robust_order`: the first is the headline one."""
    role = scheme_roles(schemes, roles)
    out = {}
    for r in robust_order(schemes, role):
        imp, pv = compare(schemes, alternative, r, role)
        out[r] = {b: {c: {"improvement_pct": imp[b][c], "wilcoxon_p": pv[b][c]} for c in imp[b]} for b in imp}
    return out


def headroom(schemes: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> dict[str, dict[str, float]]:
    """Per scheme and condition, the share of the Original-to-oracle gap it closes,
    (original − scheme) / (original − oracle): 0 = as Original, 1 = as the oracle ({} without
    both schemes; NaN where the oracle is no better than Original)."""
    if "oracle" not in schemes or "original" not in schemes:
        return {}
    out: dict[str, dict[str, float]] = {}
    for s, row in schemes.items():
        if s in ("original", "oracle"):
            continue
        out[s] = {}
        for c, r in row.items():
            gap = schemes["original"][c]["mean"] - schemes["oracle"][c]["mean"]
            out[s][c] = (schemes["original"][c]["mean"] - r["mean"]) / gap if gap > 0 else float("nan")
    return out


def _finite(obj: Any) -> Any:
    """Replace non-finite floats (JSON has none) by ``None``, recursively."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def build_results(config: dict[str, Any], schemes: dict, equilibrium: dict, timing: dict,
                  alternative: str = "two-sided", roles: Mapping[str, str] | None = None, **extra: Any) -> dict[str, Any]:
    """Assemble ``results.json`` (``config`` with ±inf written as ``"inf"``/``"-inf"``,
    non-finite numbers elsewhere as ``null``); ``roles``: each scheme's role (default: the
    built-in schemes'); ``extra`` entries (``equilibrium_pgd``, ``selection``, ``environment``)
    are added as given."""
    comps = comparisons(schemes, alternative, roles)
    primary = comps[next(iter(comps))] if comps else {}  # the headline robust scheme (robust_order's first)
    imp = {b: {c: v["improvement_pct"] for c, v in row.items()} for b, row in primary.items()}
    pv = {b: {c: v["wilcoxon_p"] for c, v in row.items()} for b, row in primary.items()}
    out = {"config": config_as_json(config), "schemes": schemes, "roles": scheme_roles(schemes, roles),
           "improvement_pct": imp, "wilcoxon_p": pv,
           "comparisons": _finite(comps), "headroom": _finite(headroom(schemes)),
           "equilibrium": _finite(equilibrium), "timing_s": timing}
    out.update({k: _finite(v) for k, v in extra.items()})
    return out


def _label(c: str) -> str:
    return CONDITION_LABELS.get(c, c)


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
    comps = results.get("comparisons") or ({"robust": {b: {c: {"improvement_pct": results["improvement_pct"][b][c],
                                                               "wilcoxon_p": results["wilcoxon_p"][b][c]}
                                                           for c in results["improvement_pct"][b]}
                                                       for b in results["improvement_pct"]}}
                                           if results.get("improvement_pct") else {})
    robust = set(comps) | {s for s, r in (results.get("roles") or {}).items() if r == "robust"}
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
    for key, title in (("equilibrium", "Equilibrium check on the final Robust parameters"),
                       ("equilibrium_pgd", "Per-sample minimax check on the final Robust (PGD) point")):
        eq = results.get(key) or {}
        if not eq:
            continue
        if eq.get("skipped"):
            lines += ["", "Equilibrium checks: skipped (equilibrium.enabled is false)."]
            continue
        lines += ["", f"{title}:", ""]
        for k in ("is_local_nash", "is_local_minimax", "verdict", "failed", "grad_norm_min", "grad_norm_max",
                  "hess_min_eig", "hess_max_eig", "n_samples", "error"):
            if k in eq:
                v = eq[k]
                lines.append(f"- {k}: {_fmt(v) if isinstance(v, float) else v}")
    t = results.get("timing_s") or {}
    if t:
        lines += ["", "Wall time (s): " + ", ".join(f"{k} {_fmt(v) if isinstance(v, float) else v}" for k, v in t.items())]
    return "\n".join(lines) + "\n"


def load_results(out_dir: str | Path) -> dict[str, Any]:
    """Read ``results.json`` of a finished run (named errors: see :meth:`RunDir.read_results`)."""
    return RunDir(out_dir).read_results()
