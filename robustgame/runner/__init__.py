"""The experiment runner: configuration files -> trained schemes -> statistics, tables, figures.

* :func:`load_config` reads and validates a YAML configuration (:mod:`.config`);
* :func:`run_experiment` runs SPEC §4's procedure with checkpoints and resume (:mod:`.experiment`),
  as phases (:mod:`.phases`) over an experiment built once (:mod:`.build`);
* :func:`load_run` reads a finished run back (:mod:`.load`);
* :mod:`.stats` holds the confidence intervals, Wilcoxon tests and improvements;
* :mod:`.report` writes ``results.json`` and ``table.md``; :mod:`.plots` the figures.

The command line (``robustgame run/list/show``) is :mod:`robustgame.cli`.
"""

from robustgame.runner.config import ExperimentConfig, load_config
from robustgame.runner.experiment import OUTPUT_FILES, RunInterrupted, run_experiment
from robustgame.runner.load import Run, export_forecaster, load_forecaster, load_run
from robustgame.runner.report import format_table, load_results

__all__ = ["ExperimentConfig", "load_config", "run_experiment", "RunInterrupted", "OUTPUT_FILES", "format_table",
           "load_results", "Run", "load_run", "load_forecaster", "export_forecaster"]
