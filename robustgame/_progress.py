"""Progress bars (tqdm, with rate and ETA) that one switch turns off everywhere.

Every long loop of the library (dataset generation, training phases, evaluation, the
equilibrium check, sweeps) makes its bar with :func:`progress_bar`. A bar is shown unless the
caller passes ``disable=True`` or progress is off globally: :func:`set_progress` (the CLI's
``--no-progress`` calls ``set_progress(False)``), the :func:`no_progress` context manager, or
the environment variable ``ROBUSTGAME_PROGRESS=0`` (inherited by worker processes)::

    with no_progress():
        for batch in progress_bar(batches, desc="evaluate"):
            ...
"""

from __future__ import annotations

import contextlib
import os
from typing import Any, Iterable, Iterator

__all__ = ["progress_enabled", "set_progress", "no_progress", "progress_bar"]

_ENABLED: bool | None = None  # None: follow ROBUSTGAME_PROGRESS


def progress_enabled() -> bool:
    """Whether bars are shown: :func:`set_progress`'s value, else ``ROBUSTGAME_PROGRESS``
    (``0``/``false``/``no``/``off`` turn bars off), else ``True``."""
    if _ENABLED is not None:
        return _ENABLED
    return os.environ.get("ROBUSTGAME_PROGRESS", "1").strip().lower() not in ("0", "false", "no", "off")


def set_progress(enabled: bool | None) -> None:
    """Turn every bar on or off for this process (``None``: follow ``ROBUSTGAME_PROGRESS`` again)."""
    global _ENABLED
    _ENABLED = None if enabled is None else bool(enabled)


@contextlib.contextmanager
def no_progress() -> Iterator[None]:
    """Within the block, no bar is shown; the previous setting comes back after it."""
    global _ENABLED
    before = _ENABLED
    _ENABLED = False
    try:
        yield
    finally:
        _ENABLED = before


def progress_bar(iterable: Iterable | None = None, *, total: int | None = None, desc: str | None = None,
                 disable: bool = False, **kwargs: Any):
    """A ``tqdm.auto.tqdm`` bar (counts, rate, ETA), off if ``disable`` or progress is off globally.

    Args:
        iterable: what to iterate over (or ``None`` and call ``bar.update(k)`` by hand).
        total: the number of steps where ``iterable`` has no ``len``, or with no iterable.
        desc: the bar's label (``"evaluate ood"``).
        disable: ``True`` hides this bar whatever the global setting.
        **kwargs: more ``tqdm`` arguments (``unit``, ``initial``, ``leave``, ...).

    Returns:
        The tqdm object: iterate over it, or use ``update``/``set_postfix``/``close``
        (a context manager too). A disabled bar costs nothing and prints nothing.
    """
    from tqdm.auto import tqdm  # only where a bar is made: keeps `import robustgame.runner.progress` cheap

    kwargs.setdefault("dynamic_ncols", True)
    kwargs.setdefault("leave", False)
    return tqdm(iterable, total=total, desc=desc, disable=bool(disable) or not progress_enabled(), **kwargs)
