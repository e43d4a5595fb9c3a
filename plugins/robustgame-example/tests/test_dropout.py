"""The plugin's condition: sensor dropout holds the last value, and a rate of 0 is the clean set."""

import numpy as np
import pytest
import torch

import robustgame as rg
import robustgame_example  # noqa: F401  (registers the plugin's components when it is not installed)
from robustgame.errors import ConfigError
from robustgame_example import hold_last
from robustgame.testing import check_condition


def test_hold_last_repeats_the_last_step_that_arrived():
    h = torch.arange(12.0).reshape(1, 6, 2)  # steps 0..5, two channels
    lost = torch.tensor([[True, True, False, True, True, False]])  # step 0 cannot be lost
    expected = h[:, [0, 0, 2, 2, 2, 5]]
    assert torch.equal(hold_last(h, lost), expected)
    # against a plain loop over a random batch
    g = torch.Generator().manual_seed(0)
    h = torch.randn(5, 9, 3, generator=g)
    lost = torch.rand(5, 9, generator=g) < 0.5
    want = h.clone()
    for i in range(5):
        for t in range(1, 9):
            if lost[i, t]:
                want[i, t] = want[i, t - 1]
    assert torch.equal(hold_last(h, lost), want)


def test_sensor_dropout_keeps_the_condition_contract():
    assert "sensor_dropout" in rg.available("condition")
    check_condition("sensor_dropout", rate=0.3)


def test_rate_zero_scores_as_the_clean_test_set(tmp_path, plugin_config):
    from robustgame.runner import run_experiment

    cfg = plugin_config("schemes.run=[original]", "evaluation.conditions=[original, sensor_dropout]",
                        "sensor_dropout.rate=0.0", "equilibrium.enabled=false")
    res = run_experiment(cfg, tmp_path / "run", progress=False)
    row = res["schemes"]["original"]
    np.testing.assert_array_equal(row["sensor_dropout"]["per_sample"], row["original"]["per_sample"])


def test_a_rate_outside_0_1_is_a_named_error(plugin_config):
    with pytest.raises(ConfigError, match=r"sensor_dropout.rate must be in \[0, 1\)"):
        plugin_config("sensor_dropout.rate=1.5")
