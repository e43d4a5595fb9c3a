"""Experiment configurations: YAML read safely, composed, interpolated and typed by OmegaConf.

* :mod:`.schema` — the sections, key by key (dataclasses, read as OmegaConf structured configs);
* :mod:`.loader` — composition (``defaults:``), overrides, interpolation and validation (:func:`load_config`);
* :mod:`.yaml_io` — the safe YAML reader and writer;
* :mod:`.view` — ``robustgame config``: every key with its value and default;
* :mod:`.derived` — the component arguments the runner derives from the data.
"""

from robustgame.configuration.loader import ExperimentConfig, config_from_dict, load_config

__all__ = ["ExperimentConfig", "config_from_dict", "load_config"]
