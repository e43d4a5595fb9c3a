"""Normalizer, seeds and the on-disk cache."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robustgame.datasets import cache as cache_mod
from robustgame.datasets.base import Normalizer, resolve_dtype, split_seed
from robustgame.datasets.cache import DiskCache, atomic_savez, params_key
from robustgame.errors import ConfigError, InvalidInputError, ShapeError


def test_normalizer_fit_matches_numpy_and_round_trips():
    rng = np.random.default_rng(0)
    h = rng.normal([1.0, -3.0], [2.0, 0.5], size=(50, 7, 2))
    f = rng.normal(4.0, 3.0, size=(50, 5, 1))
    n = Normalizer.fit(torch.from_numpy(h), torch.from_numpy(f), dtype=torch.float64)
    np.testing.assert_allclose(n.history_mean.numpy(), h.reshape(-1, 2).mean(0), rtol=1e-12)
    np.testing.assert_allclose(n.history_std.numpy(), h.reshape(-1, 2).std(0), rtol=1e-12)
    np.testing.assert_allclose(n.future_std.numpy(), f.reshape(-1, 1).std(0), rtol=1e-12)
    z = n.normalize_history(torch.from_numpy(h))
    np.testing.assert_allclose(z.reshape(-1, 2).mean(0).numpy(), 0.0, atol=1e-12)
    np.testing.assert_allclose(z.reshape(-1, 2).std(0, unbiased=False).numpy(), 1.0, atol=1e-12)
    np.testing.assert_allclose(n.denormalize_history(z).numpy(), h, atol=1e-12)
    # numpy in, numpy out; float32 tensors keep their dtype
    np.testing.assert_allclose(n.denormalize_future(n.normalize_future(f)), f, atol=1e-12)
    assert n.normalize_future(torch.ones(3, 5, 1, dtype=torch.float32)).dtype == torch.float32
    kw = n.as_kwargs()
    assert set(kw) == {"history_mean", "history_std", "future_mean", "future_std"} and len(kw["history_std"]) == 2


def test_normalizer_constant_channel_and_errors():
    h = np.zeros((4, 3, 2))
    h[..., 1] = np.arange(3)
    n = Normalizer.fit(h, np.ones((4, 2, 1)))
    assert n.history_std[0] == 1.0 and n.future_std[0] == 1.0  # floored, no division by zero
    with pytest.raises(ShapeError, match="3 channels"):
        n.normalize_history(torch.zeros(2, 3, 3))
    with pytest.raises(InvalidInputError, match="empty"):
        Normalizer.fit(np.zeros((0, 3, 2)), np.zeros((0, 2, 1)))
    with pytest.raises(InvalidInputError, match="positive"):
        Normalizer([0.0], [0.0], [0.0], [1.0])
    with pytest.raises(InvalidInputError, match="NaN"):
        Normalizer([np.nan], [1.0], [0.0], [1.0])


def test_split_seed_is_stable_and_distinct():
    a = split_seed(3, "arima", "test").generate_state(4)
    assert np.array_equal(a, split_seed(3, "arima", "test").generate_state(4))
    assert not np.array_equal(a, split_seed(3, "arima", "train").generate_state(4))
    assert not np.array_equal(a, split_seed(4, "arima", "test").generate_state(4))
    # crc32-based, so the value is the same on every machine and Python run
    assert split_seed(0, "x").entropy == [0, 2363233923]
    for bad in (-1, 1.5, "0", True):
        with pytest.raises(ConfigError):
            split_seed(bad)
    assert resolve_dtype("float64") is torch.float64
    with pytest.raises(ConfigError, match="float32"):
        resolve_dtype("int8")


def test_cache_round_trip_params_and_stale(tmp_path):
    c = DiskCache(tmp_path)
    arrays = {"history": np.arange(6.0).reshape(1, 3, 2), "meta_name": np.asarray("abc")}
    p = c.save("ds", "train", {"n": 1, "seed": 0}, arrays)
    assert p.exists() and p.with_suffix(".json").exists()
    got = c.load("ds", "train", {"n": 1, "seed": 0})
    assert np.array_equal(got["history"], arrays["history"]) and str(got["meta_name"]) == "abc"
    # other parameters -> other file -> nothing cached yet
    assert c.load("ds", "train", {"n": 2, "seed": 0}) is None
    assert c.path("ds", "train", {"n": 2, "seed": 0}) != p
    # a file whose stored parameters differ (e.g. copied by hand) is not trusted
    p.rename(c.path("ds", "train", {"n": 3, "seed": 0}))
    with pytest.warns(RuntimeWarning, match="other parameters"):
        assert c.load("ds", "train", {"n": 3, "seed": 0}) is None


def test_cache_corrupt_file_is_ignored(tmp_path):
    c = DiskCache(tmp_path)
    path = c.path("ds", "test", {"a": 1})
    path.write_bytes(b"PK\x03\x04 truncated")
    with pytest.warns(RuntimeWarning, match="unreadable"):
        assert c.load("ds", "test", {"a": 1}) is None


def test_atomic_save_interrupted_leaves_no_file(tmp_path, monkeypatch):
    target = tmp_path / "x.npz"
    atomic_savez(target, {"a": np.ones(3)})

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cache_mod.np, "savez", boom)
    with pytest.raises(KeyboardInterrupt):
        atomic_savez(target, {"a": np.zeros(3)})
    # the old file is intact and no temporary file is left behind
    assert np.array_equal(np.load(target, allow_pickle=False)["a"], np.ones(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.npz"]
    with pytest.raises(TypeError, match="object"):
        atomic_savez(tmp_path / "y.npz", {"a": np.array([{}], dtype=object)})


def test_params_key_and_default_dir(monkeypatch, tmp_path):
    assert params_key({"a": 1, "b": [1, 2]}) == params_key({"b": [1, 2], "a": 1})
    assert params_key({"a": 1}) != params_key({"a": 1.5})
    monkeypatch.setenv("ROBUSTGAME_CACHE", str(tmp_path / "c"))
    assert cache_mod.default_cache_dir() == tmp_path / "c"
    monkeypatch.delenv("ROBUSTGAME_CACHE")
    assert cache_mod.default_cache_dir().parts[-2:] == (".cache", "robustgame")
