"""Experiment configurations: YAML read safely, validated against a schema of dataclasses.

* :mod:`.schema` — the sections, key by key;
* :mod:`.loader` — reading, overrides and validation (:func:`load_config`);
* :mod:`.yaml_io` — the safe YAML reader and writer;
* :mod:`.view` — ``robustgame config``: every key with its value and default;
* :mod:`.derived` — the component arguments the runner derives from the data.
"""

from robustgame.configuration.loader import ExperimentConfig, config_from_dict, load_config

__all__ = ["ExperimentConfig", "config_from_dict", "load_config"]
