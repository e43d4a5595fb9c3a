"""Progress bars for the runner's phases: :mod:`robustgame._progress` under the runner's name.

The implementation lives outside :mod:`robustgame.runner` so that datasets can use it without
importing the runner (whose package imports the whole experiment machinery).
"""

from robustgame._progress import no_progress, progress_bar, progress_enabled, set_progress

__all__ = ["progress_enabled", "set_progress", "no_progress", "progress_bar"]
