"""Every registered dataset, made by name with small arguments, passes :func:`robustgame.testing.check_dataset`.

Each name needs an entry in :data:`ARGS` (a test fails for a registered dataset without one,
so a new dataset cannot go unchecked): a function of a temporary folder that returns small
construction arguments, as a configuration would give them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import yaml

from highd_fixture import swap, write_recording
from robustgame import available
from robustgame.testing import check_dataset


def _highd(tmp: Path) -> dict[str, Any]:
    for rec in range(1, 3):
        write_recording(tmp / "highd", rec, swap(v_ego=25 + rec))
    return {**yaml.safe_load("seed: 3\nfractions: [0.5, 0.25, 0.25]\n"), "root": str(tmp / "highd")}


def _arrays(tmp: Path) -> dict[str, Any]:
    """Two small CSV files of a damped oscillator (position, velocity): one in, one out of distribution."""
    t = np.arange(120) * 0.1
    for name, freq in (("in.csv", 1.0), ("ood.csv", 2.5)):
        x, v = np.exp(-0.05 * t) * np.cos(freq * t), -freq * np.exp(-0.05 * t) * np.sin(freq * t)
        np.savetxt(tmp / name, np.stack([x, v], 1), delimiter=",", header="px,vx", comments="")
    return {"path": str(tmp / "in.csv"), "ood_path": str(tmp / "ood.csv"), "history_len": 8, "horizon": 4,
            "stride": 4, "dt": 0.1}


ARGS: dict[str, Callable[[Path], dict[str, Any]]] = {
    "arima": lambda tmp: yaml.safe_load("seed: 3\nn_train: 40\nn_test: 10\nn_ood: 10\nreal_series: [nile]\n"),
    "lane_change": lambda tmp: {**yaml.safe_load("seed: 3\nn_train: 3\nn_test: 2\nn_ood: 2\nn_extra: 2\n"
                                                 "progress: false\n"), "cache_dir": str(tmp / "cache")},
    "highd": _highd,
    "arrays": _arrays,
}


@pytest.mark.parametrize("name", available("dataset"))
def test_contract(name: str, tmp_path: Path) -> None:
    assert name in ARGS, (f"dataset {name!r} is registered but has no entry in ARGS of {__file__}: add small "
                          f"construction arguments for it so that its contract is checked")
    check_dataset(name, **ARGS[name](tmp_path))
