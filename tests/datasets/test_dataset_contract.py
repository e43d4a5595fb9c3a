"""Every registered dataset, made by name from a configuration, honours the dataset contract."""

from __future__ import annotations

import dataclasses

import pytest
import torch
import yaml

from highd_fixture import swap, write_recording
from robustgame import available, make
from robustgame.datasets.base import DatasetInfo, Normalizer

CONFIGS = {
    "arima": "name: arima\nseed: 3\nn_train: 40\nn_test: 10\nn_ood: 10\nreal_series: [nile]\n",
    "lane_change": "name: lane_change\nseed: 3\nn_train: 3\nn_test: 2\nn_ood: 2\nn_extra: 2\nprogress: false\n",
    "highd": "name: highd\nseed: 3\nfractions: [0.5, 0.25, 0.25]\n",
}


@pytest.mark.parametrize("name", ["arima", "lane_change", "highd"])
def test_contract(name, tmp_path):
    assert name in available("dataset")
    cfg = yaml.safe_load(CONFIGS[name])
    kwargs = {k: v for k, v in cfg.items() if k != "name"}
    if name == "highd":
        for rec in range(1, 3):
            write_recording(tmp_path / "highd", rec, swap(v_ego=25 + rec))
        kwargs["root"] = str(tmp_path / "highd")
    else:
        kwargs["cache_dir"] = str(tmp_path / "cache")
    ds = make("dataset", cfg["name"], dtype="float64", **kwargs)
    info = ds.info
    assert isinstance(info, DatasetInfo)
    assert {f.name for f in dataclasses.fields(info)} >= {"history_len", "in_channels", "horizon", "out_channels",
                                                            "state_dim", "adversary_channels", "channel_names", "dt"}
    assert len(info.channel_names) == info.in_channels
    assert {"train", "test", "ood", "extra"} <= set(ds.split_names)
    for split in ds.split_names:
        td = ds.split(split)
        n = td.batch_size[0]
        assert td.batch_dims == 1 and set(td.keys()) == {"history", "future", "x0"}
        assert td["history"].shape == (n, info.history_len, info.in_channels)
        assert td["future"].shape == (n, info.horizon, info.out_channels)
        assert td["x0"].shape == (n, info.state_dim)
        assert td.device is None or td.device.type == "cpu"
        assert all(t.dtype == torch.float64 for t in td.values())
    norm = ds.normalizer
    assert isinstance(norm, Normalizer)
    assert norm.history_mean.shape == (info.in_channels,) and norm.future_std.shape == (info.out_channels,)
    tr = ds.split("train")
    torch.testing.assert_close(norm.history_mean, tr["history"].reshape(-1, info.in_channels).mean(0))
