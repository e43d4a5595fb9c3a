"""Lets the tests import the plugin from this checkout when it is not installed, and gives them
the plugin's configuration shrunk to a few seconds."""

import sys
from pathlib import Path

import pytest

PLUGIN = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(PLUGIN))

CONFIG = PLUGIN / "configs" / "trades_dropout.yaml"
#: configs/trades_dropout.yaml at a size that runs in seconds
SMALL = ["dataset.n_train=48", "dataset.n_test=24", "dataset.n_ood=24", "dataset.n_extra=48",
         "selection.data={split: extra, dataset: {seed: 1000, n_extra: 24}}", "selection.every=4",
         "pretrain.epochs=5", "finetune.epochs=2", "pgd.iterations=8", "trades.iterations=8",
         "trades.diagnostic_steps=5", "attack.steps=5", "equilibrium.n_samples=16"]


@pytest.fixture
def plugin_files():
    """``(the plugin's configuration file, the overrides that shrink it)``."""
    return CONFIG, list(SMALL)


@pytest.fixture
def plugin_config():
    import robustgame_example  # noqa: F401
    from robustgame.configuration import load_config

    return lambda *extra: load_config(CONFIG, SMALL + list(extra))
