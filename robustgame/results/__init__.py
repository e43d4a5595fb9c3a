"""A finished run's numbers, for scripts and people: ``results.json`` and ``table.md``
(:mod:`.report`), the figures (:mod:`.figures`) and the statistics (:mod:`.stats`). Reading a
run folder back is :mod:`robustgame.analysis`."""

from robustgame.results.report import format_table

__all__ = ["format_table"]
