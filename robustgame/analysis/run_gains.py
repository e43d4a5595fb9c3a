"""The history gains of every scheme's forecaster in finished runs (``robustgame gains``).

Which history steps each trained forecaster responds to, and how strongly
(:mod:`robustgame.forecasters.gains`), on a split of the run's own data or on one of its
``evaluation.extra`` test sets: what a scheme's training changed, in numbers a reader can
check against the threat model (``l1``: what a box attack can do) and against noise (``l2``).
"""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Sequence

from robustgame.errors import ConfigError, UnknownComponentError

__all__ = ["gains_of_runs", "format_gains", "default_split"]

STATS = ("total", "recent", "l1", "l2")


def _split(run, split: str):
    """The split (or extra test set) ``split`` of ``run``, on the run's device and dtype."""
    from robustgame.configuration.schema import DataRef

    extra = run.config.evaluation.extra
    if split in extra:
        return run.experiment.data_ref(extra[split], f"evaluation.extra.{split}")
    names = list(run.dataset().split_names)
    if split not in names:
        raise ConfigError(f"run {run.path} has no split or extra test set {split!r}; splits: {names}, "
                          f"extra: {sorted(extra)}")
    return run.experiment.data_ref(DataRef(split=split), "--split")


def default_split(run) -> str:
    """The split :func:`gains_of_runs` reads unless told: the first shifted split a condition
    of the run reads (``ood`` in the shipped configurations), else the original test split."""
    from robustgame.conditions.base import ORIGINAL_SPLIT, first_shifted

    shifted = first_shifted(run.config.evaluation.conditions, run.config)
    return shifted[1] if shifted is not None else ORIGINAL_SPLIT


def gains_of_runs(paths: Sequence[str | Path], split: str | None = None, schemes: Sequence[str] | None = None, *,
                  lead: int | None = None, recent: int = 5, out_channel: int = 0,
                  in_channel: int = 0) -> dict[str, dict[str, list[float]]]:
    """``{scheme: {stat: [mean over the split's examples, one per run]}}`` for the runs in
    ``paths`` (every scheme each run trained, in its order, unless ``schemes`` names some), on
    ``split`` (a split of the runs' dataset or a name of ``evaluation.extra``; default: the
    first run's :func:`default_split`).

    Raises:
        ConfigError: a split the runs do not have.
        UnknownComponentError: a named scheme that a run did not train.
    """
    from robustgame.forecasters.gains import history_gains
    from robustgame.analysis.load import load_run

    out: dict[str, dict[str, list[float]]] = {}
    for path in paths:
        run = load_run(path)
        if split is None:
            split = default_split(run)
        names = list(schemes) if schemes else list(run.config.schemes.run)
        missing = [s for s in names if s not in run.config.schemes.run]
        if missing:
            raise UnknownComponentError(f"run {run.path} trained no {missing}; schemes: {run.config.schemes.run}")
        history = _split(run, split).get("history")
        for s in names:
            g = history_gains(run.forecaster(s), history, lead=lead, recent=recent,
                              out_channel=out_channel, in_channel=in_channel).means()
            for k in STATS:
                out.setdefault(s, {}).setdefault(k, []).append(g[k])
    return out


def format_gains(gains: dict[str, dict[str, list[float]]], title: str) -> str:
    """A Markdown table: the mean over runs of each statistic, ± the standard deviation over
    runs where there are several."""
    lines = [f"## {title}", "", "| scheme | total | recent | l1 | l2 |", "|---|---|---|---|---|"]
    for s, stats in gains.items():
        cells = []
        for k in STATS:
            v = stats[k]
            m = statistics.fmean(v)
            cells.append(f"{m:.3f}" if len(v) == 1 else f"{m:.3f} ± {statistics.stdev(v):.3f}")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
