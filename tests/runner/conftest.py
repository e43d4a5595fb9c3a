"""A tiny ARIMA configuration for the runner's tests (seconds per run on 2 cores)."""

from __future__ import annotations

from pathlib import Path

import pytest

from robustgame.configuration import load_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
TINY = [
    "name=tiny", "dataset.n_train=48", "dataset.n_test=24", "dataset.n_ood=24", "dataset.n_extra=48",
    "dataset.real_series=[nile]", "dataset.real_stride=10",
    "forecaster.hidden_size=16", "adversary.hidden_size=16",
    "pretrain.epochs=3", "pretrain.batch_size=16", "finetune.epochs=2", "finetune.batch_size=16",
    "game.iterations=4", "equilibrium.n_samples=24", "evaluation.n_trajectories=2",
    "pgd.iterations=4", "attack.steps=10", "attack.restarts=1", "selection.data=null",
    "oracle.data={split: ood, dataset: {seed: 77, n_ood: 96}}",
]


def make_tiny(*extra: str):
    """configs/arima_quick.yaml shrunk to 48 training series and 4 game iterations."""
    return load_config(CONFIGS / "arima_quick.yaml", TINY + list(extra))


@pytest.fixture(scope="session")
def tiny():
    return make_tiny
