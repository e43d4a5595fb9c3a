"""The experiment driver: it orders a run's phases, checkpoints them, resumes them and handles Ctrl-C.

* :func:`run_experiment` runs a configuration (:mod:`robustgame.configuration`) as phases
  (:mod:`.phases`): pre-training, every registered scheme (:mod:`robustgame.schemes`), the
  evaluation on every registered condition (:mod:`robustgame.conditions`), each scheme's
  diagnostics and the report (:mod:`robustgame.results`), over an experiment built once
  (:mod:`.build`), in a run folder it holds (:mod:`.rundir`).

The driver imports the schemes and conditions, never the other way round: what a scheme may ask
of the run is the small protocol of :mod:`robustgame.schemes.base`. Reading a finished run back
is :mod:`robustgame.analysis`; sweeps are :mod:`robustgame.sweeps`; the command line
:mod:`robustgame.cli`.
"""

from robustgame.configuration import ExperimentConfig, load_config
from robustgame.runner.experiment import OUTPUT_FILES, RunInterrupted, run_experiment

__all__ = ["ExperimentConfig", "load_config", "run_experiment", "RunInterrupted", "OUTPUT_FILES"]
