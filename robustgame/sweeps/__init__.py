"""Sweeps over seeds and configuration values: the plan (:mod:`.plan`), its execution on Ray
(:mod:`.run`), and the statistics across runs (:mod:`.summary`)."""
