"""Exceptions and warnings raised by robustgame.

Every error names the problem and, where there is one, the fix.
"""

from __future__ import annotations


class RobustGameError(Exception):
    """Base class of robustgame's own errors."""


class UnknownComponentError(RobustGameError, KeyError):
    """An unknown component kind or name was asked of the registry.

    A ``KeyError`` subclass so that ``except KeyError`` keeps working; its message
    lists what is available and the closest matches.
    """

    def __str__(self) -> str:  # KeyError would quote the message; show it as written
        return str(self.args[0]) if self.args else ""


class DuplicateComponentError(RobustGameError, ValueError):
    """A component name is registered twice without ``override=True``."""


class ShapeError(RobustGameError, ValueError):
    """A tensor has the wrong shape; the message says expected versus got."""


class InvalidInputError(RobustGameError, ValueError):
    """Input values are invalid (NaN or inf, bounds in the wrong order, ...)."""


class InfeasibleProblemError(RobustGameError, ValueError):
    """A controller's problem has no feasible point for some batch rows."""


class SolverFailedError(RobustGameError, RuntimeError):
    """A numerical solver failed; the message names the solver and the rows."""


class ConfigError(RobustGameError, ValueError):
    """A configuration file or override is invalid (unknown key, wrong type, ...)."""


class PluginLoadWarning(UserWarning):
    """A plugin entry point failed to load; the others still load."""


class RunFolderError(RobustGameError, ValueError):
    """A run's output folder cannot be used: it holds another run, files of its own, or is read-only."""


class RunLockedError(RunFolderError):
    """Another live process holds the run folder (its pid and host are in the message)."""


class CorruptFileError(RobustGameError, ValueError):
    """A file the runner reads back (checkpoint, ``results.json``) is empty, truncated or foreign;
    the message starts with what it is and names the file: ``corrupt checkpoint: <path>: ...``."""


class TooFewSamplesWarning(UserWarning):
    """Confidence intervals or p-values were computed from too few samples to mean much."""


class CompositionWarning(UserWarning):
    """Modules composed by hand (a ``TensorDictSequential``) do not pass each other what they
    write: e.g. an adversary writes ``history_adv`` and the forecaster after it reads the clean
    ``history``, so the attack has no effect. The message names the keys and the fix; turn it into
    an error with ``warnings.simplefilter("error", CompositionWarning)``."""
