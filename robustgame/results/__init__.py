"""A finished run's numbers, for scripts and people: ``results.json`` and ``table.md``
(:mod:`.report`), the figures (:mod:`.figures`) and the statistics (:mod:`.stats`)."""

from robustgame.results.report import format_table, load_results

__all__ = ["format_table", "load_results"]
