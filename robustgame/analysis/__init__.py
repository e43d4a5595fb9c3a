"""Using finished runs: their models and data back (:mod:`.load`), what the trained
forecasters respond to (:mod:`.gains`, ``robustgame gains``), and a sweep's runs as one table
(:mod:`robustgame.analysis.sweep_results`)."""

from robustgame.analysis.load import Run, export_forecaster, load_forecaster, load_results, load_run
from robustgame.analysis.sweep_results import load_sweep, load_sweep_frame

__all__ = ["Run", "load_run", "load_results", "load_forecaster", "export_forecaster", "load_sweep",
           "load_sweep_frame"]
