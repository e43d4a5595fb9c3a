"""Per-step metrics: ``metrics.csv`` in the run folder, and optionally a torchrl logger.

``metrics.csv`` has one row per training step (an epoch of an MSE phase, an outer step of a
game) with the columns of :data:`COLUMNS` (empty where a phase has no such number). It is
appended to as the run goes, and rewritten from the checkpoint on resume, so it never holds
rows of steps that a resumed run repeats. With ``logger: {type: tensorboard}`` (or ``wandb``,
``mlflow``, ``csv``; :mod:`robustgame.configuration.logger`) every number is also sent to that
logger of :mod:`torchrl.record.loggers`, under ``<phase>/<name>`` at the phase's own step (each
phase has its own step axis, 1, 2, ... as in ``metrics.csv``), with the resolved configuration as
hyperparameters and the final table's means under ``results/<scheme>/<condition>``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Iterable, Mapping

from robustgame.atomic_io import atomic_write_text

__all__ = ["COLUMNS", "MetricsWriter", "rows_from_logs", "make_logger", "flatten_config"]

#: Column -> the key of a trainer's row it is read from. The game's gradient norms are named
#: by player here (the solvers' logs say min/max, for the min and max players).
COLUMNS: dict[str, str] = {
    "phase": "", "step": "", "loss": "loss", "game_cost": "game_cost", "grad_norm_forecaster": "grad_norm_min",
    "grad_norm_adversary": "grad_norm_max", "regret": "regret", "perturbation_penalty": "perturbation_penalty",
    "validation_score": "validation_score", "controller_fallback_rows": "controller_fallback_rows",
    "controller_active_share": "controller_active_share", "step_time_s": "step_time_s",
}


def _cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return repr(float(v)) if isinstance(v, float) else str(v)


def _line(phase: str, step: int, row: Mapping[str, Any]) -> list[str]:
    return [phase, str(step)] + [_cell(row.get(src)) for col, src in COLUMNS.items() if src]


def rows_from_logs(logs: Mapping[str, Any], phases: Iterable[str]) -> list[list[str]]:
    """The CSV lines of finished or checkpointed phases from their trainers' logs
    (``{"key": [value per step]}``)."""
    lines = []
    for phase in phases:
        log = logs.get(phase)
        if not isinstance(log, Mapping) or not log:
            continue
        n = max(len(v) for v in log.values())
        for i in range(n):
            lines.append(_line(phase, i + 1, {k: v[i] for k, v in log.items() if i < len(v)}))
    return lines


class MetricsWriter:
    """Writes ``metrics.csv`` (and forwards to a torchrl logger, if one is configured).

    Args:
        path: the CSV file.
        logger: a :class:`torchrl.record.loggers.Logger`, or ``None``.
    """

    def __init__(self, path: Path, logger=None) -> None:
        self.path = Path(path)
        self.logger = logger

    def reset(self, lines: list[list[str]]) -> None:
        """Rewrite the file with a header and ``lines`` (what the checkpoint holds)."""
        import io

        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(list(COLUMNS))
        w.writerows(lines)
        atomic_write_text(self.path, buf.getvalue())

    def __call__(self, phase: str, step: int, row: Mapping[str, Any]) -> None:
        with open(self.path, "a", newline="", encoding="utf-8") as fh:
            csv.writer(fh).writerow(_line(phase, step, row))
        if self.logger is not None:
            for k, v in row.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v)):
                    self.logger.log_scalar(f"{phase}/{k}", float(v), step=int(step))

    def log_config(self, config: Mapping[str, Any]) -> None:
        """The resolved configuration, flattened (``game.lambda_f: 2.0``), as the logger's hyperparameters."""
        if self.logger is not None:
            self.logger.log_hparams(flatten_config(config))

    def log_results(self, results: Mapping[str, Any]) -> None:
        """The final table's means: ``results/<scheme>/<condition>`` (step 0)."""
        if self.logger is None:
            return
        for scheme, by_cond in (results.get("schemes") or {}).items():
            for cond, entry in by_cond.items():
                mean = entry.get("mean") if isinstance(entry, Mapping) else None
                if isinstance(mean, (int, float)) and math.isfinite(float(mean)):
                    self.logger.log_scalar(f"results/{scheme}/{cond}", float(mean), step=0)
        flush = getattr(self.logger, "flush", None)
        if callable(flush):
            flush()


def flatten_config(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"game": {"lambda_f": 2.0}}`` -> ``{"game.lambda_f": 2.0}``; lists and ``None`` as text
    (what every torchrl logger's ``log_hparams`` accepts)."""
    out: dict[str, Any] = {}
    for k, v in config.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            out.update(flatten_config(v, key + "."))
        elif isinstance(v, (bool, int, float, str)):
            out[key] = v
        else:
            out[key] = str(v)
    return out


def make_logger(spec: Mapping[str, Any] | None, out: Path, name: str):
    """A torchrl logger from the configuration's ``logger`` section (``None``: none), writing
    under ``<out>/logs``; ``logger.name`` (default ``name``) is the experiment's name there."""
    if not spec or not spec.get("type"):
        return None
    from robustgame.configuration.logger import check_logger_backend
    from torchrl.record.loggers import get_logger

    check_logger_backend(spec)
    kwargs = {k: dict(v) for k, v in spec.items() if k.endswith("_kwargs")}
    return get_logger(spec["type"], logger_name=str(out / "logs"), experiment_name=spec.get("name") or name, **kwargs)
