"""Using finished runs: their models and data back (:mod:`.load`), and what the trained
forecasters respond to (:mod:`.gains`, ``robustgame gains``)."""

from robustgame.analysis.load import Run, export_forecaster, load_forecaster, load_results, load_run

__all__ = ["Run", "load_run", "load_results", "load_forecaster", "export_forecaster"]
