"""Every component is built once on stand-in data before any work: bad arguments are named errors (issue 16)."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from robustgame.errors import ConfigError
from robustgame.configuration.loader import load_config
from robustgame.runner.preflight import check_memory, preflight

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize("name", ["arima_quick.yaml", "arima.yaml", "lane_change.yaml"])
def test_the_shipped_configurations_pass_quickly_and_leave_the_generators_alone(name):
    cfg = load_config(CONFIGS / name)
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    t0 = time.perf_counter()
    preflight(cfg)
    assert time.perf_counter() - t0 < 5.0  # no data generated, nothing trained
    assert torch.equal(torch.rand(3), expected)


@pytest.mark.parametrize("overrides, match", [
    (["adversary.hidden_size=-3"], r"^adversary \('mlp'\): .*hidden_size"),
    (["controller.u_min=[.nan]"], r"^controller \('mpc_native'\): .*u_min contains NaN"),
    (["controller.u_min=[2.0]", "controller.u_max=[1.0]"], r"^controller \('mpc_native'\): .*u_min > u_max"),
    ([f"dataset.n_train={10**12}"], r"dataset 'arima': its splits .*GiB for their arrays alone"),
    (["device=cuda:7"], r"device 'cuda:7': this machine has \d+ CUDA device"),
])
def test_a_component_that_cannot_be_built_is_a_config_error_naming_its_section(tmp_path, overrides, match):
    cfg = load_config(CONFIGS / "arima_quick.yaml", overrides)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=match):
        preflight(cfg)
    assert time.perf_counter() - t0 < 2.0  # found before any MemoryError or training


@pytest.mark.parametrize("override, match", [
    ("forecaster.hidden_size=abc", r"^forecaster.hidden_size must be an integer, got 'abc'"),
    ("solver.lr_min=abc", r"^solver.lr_min must be a number, got 'abc'"),
    ("dataset.n_train=1e12", r"^dataset.n_train must be an integer, got 1000000000000.0"),
])
def test_an_argument_of_the_wrong_type_is_refused_when_read_before_preflight(override, match):
    # the components' annotated types are checked by the loader, so these never reach a build
    with pytest.raises(ConfigError, match=match):
        load_config(CONFIGS / "arima_quick.yaml", [override])


def test_the_memory_bound_is_the_arrays_of_every_split():
    ds = SimpleNamespace(name="toy", sizes={"train": 100, "test": 28})
    info = SimpleNamespace(history_len=4, in_channels=2, horizon=3, out_channels=1, state_dim=1)
    need32 = 128 * (8 + 3 + 1) * 4  # 6144 bytes
    check_memory(ds, info, "float32", limit=need32)  # exactly fits
    with pytest.raises(ConfigError, match="n_train"):
        check_memory(ds, info, "float32", limit=need32 - 1)
    with pytest.raises(ConfigError):
        check_memory(ds, info, "float64", limit=need32)  # twice the bytes
