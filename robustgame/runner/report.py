"""``results.json`` and ``table.md``: the numbers of a finished run, for scripts and people.

``results.json`` has exactly this shape (scripts rely on it)::

    {"config": {...},
     "schemes": {SCHEME: {CONDITION: {"mean": float, "ci95": [lo, hi], "per_sample": [...]}}},
     "improvement_pct": {BASELINE: {CONDITION: float}},
     "wilcoxon_p": {BASELINE: {CONDITION: float}},
     "equilibrium": {...check_equilibrium report...},
     "timing_s": {...}}
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

from robustgame.runner.config import BASELINES
from robustgame.runner.plots import CONDITION_LABELS, SCHEME_STYLE
from robustgame.runner import stats

__all__ = ["compare", "build_results", "format_table", "load_results", "RESULT_KEYS"]

RESULT_KEYS = ("config", "schemes", "improvement_pct", "wilcoxon_p", "equilibrium", "timing_s")


def compare(schemes: Mapping[str, Mapping[str, Mapping[str, Any]]], alternative: str = "two-sided"
            ) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    """Improvement % and paired Wilcoxon p-values of ``robust`` against each baseline run."""
    robust = schemes["robust"]
    imp: dict[str, dict[str, float]] = {}
    pv: dict[str, dict[str, float]] = {}
    for b in BASELINES:
        if b not in schemes:
            continue
        imp[b], pv[b] = {}, {}
        for cond, r in robust.items():
            base = schemes[b][cond]
            imp[b][cond] = stats.improvement_pct(r["mean"], base["mean"])
            pv[b][cond] = stats.wilcoxon_p(r["per_sample"], base["per_sample"], alternative)
    return imp, pv


def _finite(obj: Any) -> Any:
    """Replace non-finite floats (JSON has none) by ``None``, recursively."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def _inf_as_text(obj: Any) -> Any:
    """JSON has no infinities: write ±inf (e.g. a missing bound) as the strings "inf"/"-inf"."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, dict):
        return {k: _inf_as_text(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_inf_as_text(v) for v in obj]
    return obj


def build_results(config: dict[str, Any], schemes: dict, equilibrium: dict, timing: dict,
                  alternative: str = "two-sided") -> dict[str, Any]:
    """Assemble ``results.json`` (``config`` with ±inf written as ``"inf"``/``"-inf"``,
    non-finite numbers of the equilibrium report as ``null``)."""
    imp, pv = compare(schemes, alternative)
    return {"config": _inf_as_text(config), "schemes": schemes, "improvement_pct": imp, "wilcoxon_p": pv,
            "equilibrium": _finite(equilibrium), "timing_s": timing}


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
    header = "| scheme | " + " | ".join(f"{CONDITION_LABELS.get(c, c)} (n={len(schemes['robust'][c]['per_sample'])})"
                                         for c in conds) + " |"
    lines += [header, "|---" * (len(conds) + 1) + "|"]
    for s, row in schemes.items():
        cells = [f"{_fmt(row[c]['mean'])} [{_fmt(row[c]['ci95'][0])}, {_fmt(row[c]['ci95'][1])}]" for c in conds]
        name = SCHEME_STYLE.get(s, (s,))[0]
        lines.append(f"| {'**' + name + '**' if s == 'robust' else name} | " + " | ".join(cells) + " |")
    imp, pv = results["improvement_pct"], results["wilcoxon_p"]
    if imp:
        alt = cfg.get("evaluation", {}).get("alternative", "two-sided")
        lines += ["", f"Robust against each baseline: improvement of the mean, 100·(baseline − robust)/baseline, and "
                      f"the paired Wilcoxon signed-rank p-value ({alt}).", ""]
        lines += ["| Robust vs | " + " | ".join(CONDITION_LABELS.get(c, c) for c in conds) + " |",
                  "|---" * (len(conds) + 1) + "|"]
        for b in imp:
            cells = [f"{imp[b][c]:+.2f} % (p = {_fmt_p(pv[b][c])})" for c in conds]
            lines.append(f"| {SCHEME_STYLE.get(b, (b,))[0]} | " + " | ".join(cells) + " |")
    eq = results.get("equilibrium") or {}
    if eq:
        lines += ["", "Equilibrium check on the final Robust parameters:", ""]
        for k in ("is_local_nash", "is_local_minimax", "grad_norm_min", "grad_norm_max", "hess_min_eig",
                  "hess_max_eig", "n_samples", "error"):
            if k in eq:
                v = eq[k]
                lines.append(f"- {k}: {_fmt(v) if isinstance(v, float) else v}")
    t = results.get("timing_s") or {}
    if t:
        lines += ["", "Wall time (s): " + ", ".join(f"{k} {_fmt(v) if isinstance(v, float) else v}" for k, v in t.items())]
    return "\n".join(lines) + "\n"


def load_results(out_dir: str | Path) -> dict[str, Any]:
    """Read ``results.json`` of a finished run."""
    path = Path(out_dir) / "results.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: is {out_dir} the --out directory of a finished run?")
    return json.loads(path.read_text())
