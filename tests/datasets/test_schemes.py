"""Data Added and Random training sets."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from robustgame.datasets.base import Normalizer
from robustgame.datasets.augment import data_added, random_noise
from robustgame.errors import ConfigError, ShapeError


def toy(n, offset=0.0, p=3):
    g = torch.Generator().manual_seed(int(offset) + n)
    h = torch.randn(n, 6, p, generator=g, dtype=torch.float64) * torch.tensor([1.0, 5.0, 0.1]) + offset
    return TensorDict({"history": h, "future": torch.randn(n, 4, 2, generator=g, dtype=torch.float64),
                       "x0": torch.randn(n, 2, generator=g, dtype=torch.float64)}, batch_size=[n])


def test_data_added_appends_the_first_extra_samples():
    tr, ex = toy(10), toy(30, offset=100.0)
    out = data_added(tr, ex, 12)
    assert out.batch_size == torch.Size([22])
    assert torch.equal(out[:10]["history"], tr["history"]) and torch.equal(out[10:]["future"], ex[:12]["future"])
    assert data_added(tr, ex, 0).batch_size == torch.Size([10])
    with pytest.raises(ConfigError, match="n_extra >= 31"):
        data_added(tr, ex, 31)
    with pytest.raises(ShapeError, match="history"):
        data_added(tr, TensorDict({"history": torch.zeros(5, 6, 2), "future": torch.zeros(5, 4, 2),
                                   "x0": torch.zeros(5, 2)}, [5]), 3)


def test_random_noise_unit_variance_in_normalised_units():
    tr = toy(500)
    norm = Normalizer.fit(tr["history"], tr["future"], dtype=torch.float64)
    out = random_noise(tr, 1200, norm, torch.Generator().manual_seed(0))  # more than N: cycles permutations
    assert out.batch_size == torch.Size([1700])
    assert torch.equal(out[:500]["history"], tr["history"])
    added = out[500:]
    # each added sample is a copy of some training sample: futures and x0 unchanged
    fut = tr["future"].reshape(500, -1)
    idx = torch.cdist(added["future"].reshape(1200, -1), fut).argmin(1)
    assert torch.equal(added["future"], tr["future"][idx]) and torch.equal(added["x0"], tr["x0"][idx])
    # every training sample is used twice or three times (whole permutations, then cut)
    counts = torch.bincount(idx, minlength=500)
    assert counts.min() >= 2 and counts.max() <= 3
    eps = norm.normalize_history(added["history"]) - norm.normalize_history(tr["history"][idx])
    assert abs(eps.mean().item()) < 0.01
    assert eps.reshape(-1, 3).std(0).sub(1).abs().max().item() < 0.02  # unit variance on every channel
    # physical noise scales with the channel's std
    phys = (added["history"] - tr["history"][idx]).reshape(-1, 3).std(0)
    torch.testing.assert_close(phys, norm.history_std, rtol=0.03, atol=0)


def test_random_noise_channels_and_reproducibility():
    tr = toy(50)
    norm = Normalizer.fit(tr["history"], tr["future"], dtype=torch.float64)
    a = random_noise(tr, 20, norm, torch.Generator().manual_seed(1), channels=[1])
    b = random_noise(tr, 20, norm, torch.Generator().manual_seed(1), channels=[1])
    assert torch.equal(a["history"], b["history"])
    idx = torch.cdist(a[50:]["x0"], tr["x0"]).argmin(1)
    assert torch.equal(a[50:]["history"][..., [0, 2]], tr["history"][idx][..., [0, 2]])  # bit for bit
    assert not torch.equal(a[50:]["history"][..., 1], tr["history"][idx][..., 1])
    with pytest.raises(ConfigError, match="channels"):
        random_noise(tr, 5, norm, channels=[3])
    with pytest.raises(ConfigError, match="n_added"):
        random_noise(tr, -1, norm)


def test_random_noise_row_choice_is_the_documented_permutation():
    tr = toy(7)
    norm = Normalizer.fit(tr["history"], tr["future"], dtype=torch.float64)
    out = random_noise(tr, 16, norm, torch.Generator().manual_seed(3))
    g = torch.Generator().manual_seed(3)
    rows = torch.cat([torch.randperm(7, generator=g) for _ in range(3)])[:16]
    assert torch.equal(out[7:]["future"], tr["future"][rows]) and torch.equal(out[7:]["x0"], tr["x0"][rows])
