"""A sweep folder read back: its runs' numbers as rows or a DataFrame, and its summary as text.

::

    from robustgame.analysis import load_sweep, load_sweep_frame

    rows = load_sweep("runs/sens")          # one dict per run × scheme × condition (runs.csv's columns)
    df = load_sweep_frame("runs/sens")      # the same as a pandas DataFrame (needs pandas)
    df[df.condition == "ood"].groupby(["game.lambda_f", "scheme"])["mean"].mean()

The rows are read from the run folders themselves (every finished run's ``results.json``, as
the sweep's ``sweep.yaml`` lists them), so they are current even while a sweep is running or
after it was interrupted; ``runs.csv`` is the same table as the sweep last wrote it. A folder of
several sweeps started together (``sweeps.yaml``) gives every sweep's rows, with a ``sweep``
column first.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any, Mapping, Sequence

from robustgame.analysis.tables import check_condition_names
from robustgame.errors import ConfigError

__all__ = ["load_sweep", "load_sweep_frame", "is_sweep_dir", "sweep_summaries", "show_sweep",
           "select_summary_conditions"]


def is_sweep_dir(path: str | Path) -> bool:
    """Whether ``path`` is the ``--out`` folder of ``robustgame sweep`` (one sweep or several)."""
    from robustgame.sweeps.plan import GROUP_FILE, PLAN_FILE

    p = Path(path)
    return p.is_dir() and not (p / "results.json").is_file() and ((p / PLAN_FILE).is_file()
                                                                 or (p / GROUP_FILE).is_file())


def _plans(path: str | Path):
    from robustgame.sweeps.plan import load_plans

    if not is_sweep_dir(path):
        raise ConfigError(f"{path} is not a sweep folder (no sweep.yaml or sweeps.yaml); give the --out directory "
                          f"of robustgame sweep")
    return load_plans(path)


def load_sweep(path: str | Path) -> list[dict[str, Any]]:
    """Every finished run's numbers in the sweep folder ``path``: one dict per run × scheme ×
    condition, with the columns of ``runs.csv`` (:mod:`robustgame.sweeps.table`: the point's
    keys, ``seed``, ``scheme``, ``role``, ``condition``, ``mean``, ``ci_low``, ``ci_high``, ``n``, the
    baseline's comparison with the headline robust scheme, ...), values as Python objects.

    Raises:
        ConfigError: ``path`` is not a sweep folder, or its ``sweep.yaml`` does not read.
    """
    return _table(path)[0]


def _table(path: str | Path) -> tuple[list[dict[str, Any]], list[str]]:
    """The rows and columns of the sweep folder ``path`` (one sweep, or a group of them)."""
    from robustgame.sweeps.table import combined_table, header, run_rows

    plans = _plans(path)
    if len(plans) == 1 and Path(plans[0].out).absolute() == Path(path).absolute():
        return run_rows(plans[0]), header(plans[0])
    return combined_table(plans)


def load_sweep_frame(path: str | Path):
    """:func:`load_sweep` as a ``pandas.DataFrame`` (columns in ``runs.csv``'s order, also
    when no run has finished).

    Raises:
        MissingDependencyError: pandas is not installed (:func:`load_sweep` needs nothing).
    """
    from robustgame._optional import MissingDependencyError

    try:
        import pandas as pd
    except ImportError as exc:
        raise MissingDependencyError("load_sweep_frame needs pandas, which is not installed: pip install pandas "
                                     "(load_sweep gives the same rows as dicts)") from exc
    rows, cols = _table(path)  # the plans are read (and every run's configuration checked) once
    return pd.DataFrame(rows, columns=cols)


def sweep_summaries(path: str | Path) -> list[dict[str, Any]]:
    """The summary of each sweep in ``path``, computed from the run folders as they are now
    (:func:`robustgame.sweeps.summary.summarize`, with the significance level and the record of
    the calls that ``summary.json`` holds, if it exists); nothing is written."""
    from robustgame.sweeps.summary import summarize

    out = []
    for plan in _plans(path):
        try:
            saved = json.loads((Path(plan.out) / "summary.json").read_text())
        except (OSError, ValueError):
            saved = {}
        saved = saved if isinstance(saved, dict) else {}
        alpha = saved.get("alpha", 0.05)
        s = summarize(plan, alpha=alpha if isinstance(alpha, (int, float)) and 0 < alpha < 1 else 0.05)
        if saved.get("calls"):
            s["calls"], s["wall_s_total"] = saved["calls"], saved.get("wall_s_total", 0.0)
        out.append(s)
    return out


def _conditions(summary: Mapping[str, Any]) -> list[str]:
    for p in summary.get("points") or []:
        for row in (p.get("schemes") or {}).values():
            return list(row)
    return []


def select_summary_conditions(summary: Mapping[str, Any], names: Sequence[str]) -> dict[str, Any]:
    """A copy of a sweep's summary with only the conditions ``names`` (in that order) wherever
    it keeps numbers per condition.

    Raises:
        InvalidInputError: a condition the sweep's runs do not have (with the close ones).
    """
    have = _conditions(summary)
    check_condition_names(names, have, "the sweep")
    every = set(have)

    def keep(obj: Any) -> Any:
        if isinstance(obj, Mapping):
            if obj and set(obj) == every:  # a mapping by condition
                return {c: keep(obj[c]) for c in names}
            return {k: keep(v) for k, v in obj.items()}
        if isinstance(obj, list):
            return [keep(v) for v in obj]
        return obj

    out = copy.deepcopy(dict(summary))
    out["points"] = keep(out.get("points") or [])
    return out


def show_sweep(path: str | Path, conditions: Sequence[str] = (), compact: bool = False) -> str:
    """What ``robustgame show SWEEP_DIR`` prints: each sweep's ``summary.md`` as it would be
    written now (``compact``: one narrow row per point, comparison and condition), with only
    ``conditions`` if given."""
    from robustgame.sweeps.summary import format_summary, format_summary_compact

    parts = []
    for s in sweep_summaries(path):
        if conditions:
            s = select_summary_conditions(s, conditions)
        parts.append((format_summary_compact if compact else format_summary)(s))
    return "\n".join(parts)
