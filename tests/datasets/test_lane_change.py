"""Lane-change dataset: shapes, speed split, lane changes inside the windows, seeding, disk cache, errors.

Generation is kept small (a few dozen 8 s trials in all); the full 500/100 sets are made by
benchmarks/datasets.py.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from robustgame import make
from robustgame.errors import ConfigError

SIZES = dict(n_train=12, n_test=4, n_ood=8, n_extra=4)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("lane_change_cache")


@pytest.fixture(scope="module")
def ds(cache_dir):
    return make("dataset", "lane_change", seed=0, cache_dir=cache_dir, progress=False, dtype="float64", **SIZES)


def test_shapes_and_info(ds):
    i = ds.info
    assert (i.history_len, i.in_channels, i.horizon, i.out_channels, i.state_dim, i.dt) == (20, 8, 20, 4, 4, 0.1)
    assert i.adversary_channels == [4, 5, 6, 7] and i.ego_channels == [0, 1, 2, 3]
    assert i.channel_names[:4] == ["ego_px", "ego_py", "ego_vx", "ego_vy"] and i.channel_names[4] == "other_px"
    for split, n in (("train", 12), ("test", 4), ("ood", 8), ("extra", 4)):
        td = ds.split(split)
        assert td.batch_size == torch.Size([n])
        assert td["history"].shape == (n, 20, 8) and td["future"].shape == (n, 20, 4) and td["x0"].shape == (n, 4)
        assert torch.isfinite(td["history"]).all()


def test_x0_is_last_ego_history_state_and_future_continues_it(ds):
    td = ds.split("train")
    assert torch.equal(td["x0"], td["history"][:, -1, :4])
    assert torch.all(td["x0"][:, 0] == 0)  # px measured from the ego at the last history step
    # positions integrate the recorded velocities (trapezoid rule; the velocity includes the slip angle)
    traj = torch.cat([td["history"][:, -1:, :4], td["future"]], 1).numpy()
    dpos = np.diff(traj[..., :2], axis=1)
    vel = 0.5 * (traj[:, 1:, 2:] + traj[:, :-1, 2:]) * 0.1
    assert np.abs(dpos - vel).max() < 0.1
    # the other car's history is a second, distinct car
    assert (td["history"][..., 5] - td["history"][..., 1]).abs().max() > 1.0


def test_speed_split(ds):
    for split in ("train", "test", "extra"):
        td = ds.split(split)
        v = torch.cat([td["history"][..., [2, 3, 6, 7]].reshape(-1), td["future"][..., 2:].reshape(-1)])
        assert v.abs().max() <= 35.0
    od = ds.split("ood")
    vx = torch.cat([od["history"][..., [2, 6]].reshape(-1), od["future"][..., 2].reshape(-1)])
    assert vx.min() > 35.0


def test_lane_changes_happen_inside_the_windows(ds):
    for split in ds.split_names:
        td = ds.split(split)
        h, f = td["history"].numpy(), td["future"].numpy()
        ego_y = np.concatenate([h[..., 1], f[..., 1]], axis=1)
        # the ego starts on its lane (py ~ 0), is on the other lane (py ~ -4) at some point of the
        # window, and crosses the midline within the future
        assert np.abs(ego_y[:, 0]).max() < 2.0
        assert (f[..., 1] < -2.0).any(axis=1).all()
        assert (h[:, -1, 1] > -2.0).all()
        s = ds.summary(split)
        assert s["ego_lc_in_future"] == 1.0 and s["n"] == td.batch_size[0]
        # the other car moves from py ~ -4 toward 0 (its lane change is at least under way)
        assert (h[:, -1, 5] - h[:, 0, 5] >= -0.05).all()
        # both_in_window: whenever the lag between the crossings allows it, both are in the window
        m = ds.metadata(split)
        lag = m["other_cross"] - m["ego_cross"]
        fits = (lag <= 20 - 1 - 3) & (lag >= -20 - 17)
        assert np.all((m["other_cross"][fits] >= -20) & (m["other_cross"][fits] < 20))
        assert np.all((m["ego_cross"] >= 3) | (m["start"] == 0))
    s = ds.summary("train")
    assert 0 < s["ego_first"] < 1 and s["n_trials"] >= 12 and 0 < s["acceptance"] <= 1


def test_disk_cache_and_normalizer_beside_it(ds, cache_dir):
    norm = ds.normalizer
    names = sorted(os.listdir(cache_dir))
    assert any(n.startswith("lane_change-train-") and n.endswith(".normalizer.npz") for n in names)
    assert sum(n.endswith(".npz") and "normalizer" not in n for n in names) == 4
    # a second dataset with the same parameters loads everything from disk
    again = make("dataset", "lane_change", seed=0, cache_dir=cache_dir, progress=False, dtype="float64", **SIZES)
    for split in again.split_names:
        assert torch.equal(again.split(split)["future"], ds.split(split)["future"])
    assert again.generation_seconds == {}  # nothing was simulated
    assert torch.equal(again.normalizer.history_std, norm.history_std)
    tr = ds.split("train")
    np.testing.assert_allclose(norm.history_mean.numpy(), tr["history"].reshape(-1, 8).mean(0).numpy(), rtol=1e-12)


def test_same_seed_same_data_without_cache_and_params_change_the_key(ds, cache_dir):
    fresh = make("dataset", "lane_change", seed=0, cache=False, progress=False, dtype="float64", **SIZES)
    assert torch.equal(fresh.split("test")["history"], ds.split("test")["history"])
    other = make("dataset", "lane_change", seed=1, cache_dir=cache_dir, progress=False, dtype="float64", **SIZES)
    assert other._store().path("lane_change", "test", other._cache_params("test")) != ds._store().path(
        "lane_change", "test", ds._cache_params("test"))
    assert not torch.equal(other.split("test")["history"], ds.split("test")["history"])


def test_corrupt_cache_file_is_regenerated(tmp_path):
    a = make("dataset", "lane_change", seed=5, n_test=2, cache_dir=tmp_path, progress=False)
    ref = a.split("test")
    path = a._store().path("lane_change", "test", a._cache_params("test"))
    path.write_bytes(path.read_bytes()[:100])  # as if cut off by a crash of something else
    b = make("dataset", "lane_change", seed=5, n_test=2, cache_dir=tmp_path, progress=False)
    with pytest.warns(RuntimeWarning, match="unreadable"):
        got = b.split("test")
    assert torch.equal(got["history"], ref["history"]) and "test" in b.generation_seconds


def test_stock_behaviour_and_workers(tmp_path):
    s = make("dataset", "lane_change", seed=2, n_test=3, behaviour="stock", cache=False, progress=False)
    td = s.split("test")
    assert td.batch_size == torch.Size([3]) and (td["future"][..., 1] < -2.0).any(1).all()
    n = make("dataset", "lane_change", seed=2, n_test=3, cache=False, progress=False)
    assert not torch.equal(n.split("test")["history"], td["history"])
    # two worker processes give the same data as one
    w = make("dataset", "lane_change", seed=2, n_test=3, behaviour="stock", cache=False, progress=False, workers=2)
    assert torch.equal(w.split("test")["history"], td["history"])


def test_errors():
    with pytest.raises(ConfigError, match="behaviour"):
        make("dataset", "lane_change", behaviour="polite")
    with pytest.raises(ConfigError, match="whole number of simulation steps"):
        make("dataset", "lane_change", dt=0.125)
    with pytest.raises(ConfigError, match="n_train"):
        make("dataset", "lane_change", n_train=0)
    with pytest.raises(ConfigError, match="crossing_step"):
        make("dataset", "lane_change", crossing_step=(5, 25))
    with pytest.raises(ConfigError, match="unknown keys"):
        make("dataset", "lane_change", regimes={"ood": {"vmax": 3}})
    with pytest.raises(ConfigError, match="fewer than H"):
        make("dataset", "lane_change", trial_seconds=3.0)
    # an OoD regime that never exceeds 35 m/s cannot fill the OoD split: a clear error, not a hang
    bad = make("dataset", "lane_change", n_ood=2, cache=False, progress=False, max_trials=6,
               regimes={"ood": {"v_init": (25, 30), "v0": (25, 30), "v_cap": 33}})
    with pytest.raises(ConfigError, match=r"only 0 of 2 windows after 6 trials"):
        bad.split("ood")


def test_interrupted_generation_leaves_no_cache_file(tmp_path, monkeypatch):
    from robustgame.datasets import _highway_sim as sim

    real = sim.simulate_many
    calls = []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:  # the user presses Ctrl-C during the second chunk of trials
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(sim, "simulate_many", interrupted)
    ds = make("dataset", "lane_change", seed=9, n_test=20, cache_dir=tmp_path, progress=False)
    with pytest.raises(KeyboardInterrupt):
        ds.split("test")
    assert list(tmp_path.iterdir()) == []  # nothing half-written
    monkeypatch.setattr(sim, "simulate_many", real)
    again = make("dataset", "lane_change", seed=9, n_test=20, cache_dir=tmp_path, progress=False)
    assert again.split("test").batch_size == torch.Size([20])
    assert len([p for p in tmp_path.iterdir() if p.suffix == ".npz"]) == 1
