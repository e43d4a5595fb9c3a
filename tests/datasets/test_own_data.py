"""Dataset "arrays": the user's .csv series / .npz windows, checked against slicing by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robustgame import make
from robustgame.errors import ConfigError, InvalidInputError, ShapeError


def _write_csv(path, columns: dict[str, np.ndarray], fmt=lambda v: repr(float(v))):
    names = list(columns)
    rows = zip(*(columns[n] for n in names))
    path.write_text(",".join(names) + "\n" + "\n".join(",".join(fmt(v) if not isinstance(v, str) else v for v in r)
                                                        for r in rows) + "\n")
    return path


@pytest.fixture
def series(tmp_path):
    rng = np.random.default_rng(3)
    T = 100
    load = 10 + np.sin(np.arange(T) / 4) + 0.1 * rng.standard_normal(T)
    temp = 20 + rng.standard_normal(T)
    return _write_csv(tmp_path / "s.csv", {"time": np.arange(T).astype(float), "load": load, "temp": temp}), load, temp


def _expected_windows(x: np.ndarray, lo: int, hi: int, L: int, stride: int) -> np.ndarray:
    return np.stack([x[s:s + L] for s in range(lo, hi - L + 1, stride)])


def test_csv_windows_are_the_slices_of_each_time_ordered_segment(series):
    path, load, temp = series
    ds = make("dataset", "arrays", path=str(path), columns=["load", "temp"], future_columns=["load"],
              history_len=5, horizon=3, stride=2, dtype="float64")
    assert set(ds.split_names) == {"train", "extra", "test"}
    both = np.stack([load, temp], 1)
    for split, (lo, hi) in {"train": (0, 40), "extra": (40, 80), "test": (80, 100)}.items():  # 0.4, 0.4, 0.2
        w = _expected_windows(both, lo, hi, 8, 2)
        td = ds.split(split)
        np.testing.assert_array_equal(td["history"].numpy(), w[:, :5, :])
        np.testing.assert_array_equal(td["future"].numpy(), w[:, 5:, :1])
        np.testing.assert_array_equal(td["x0"].numpy(), w[:, 4, :1])  # x0="last": the last observed load
    i = ds.info
    assert (i.history_len, i.in_channels, i.horizon, i.out_channels, i.state_dim) == (5, 2, 3, 1, 1)
    assert i.channel_names == ["load", "temp"] and i.ego_channels == [0]


def test_normalizer_is_fit_on_the_training_windows(series):
    path, load, temp = series
    ds = make("dataset", "arrays", path=str(path), columns=["load", "temp"], future_columns=["load"],
              history_len=5, horizon=3, dtype="float64")
    h = _expected_windows(np.stack([load, temp], 1), 0, 40, 8, 1)[:, :5].reshape(-1, 2)
    np.testing.assert_allclose(ds.normalizer.history_mean.numpy(), h.mean(0), rtol=1e-12)
    np.testing.assert_allclose(ds.normalizer.history_std.numpy(), h.std(0), rtol=1e-12)


def test_numeric_x0_groups_and_ood_file(tmp_path):
    # two series at very different levels: a window that crossed them would mix 0s and 100s
    ids = ["a"] * 30 + ["b"] * 30
    v = np.r_[np.zeros(30), np.full(30, 100.0)] + np.r_[np.arange(30), np.arange(30)] * 1e-3
    path = _write_csv(tmp_path / "g.csv", {"id": ids, "v": v})
    ood = _write_csv(tmp_path / "o.csv", {"id": ["c"] * 12, "v": np.full(12, 7.0)})
    ds = make("dataset", "arrays", path=str(path), group_column="id", history_len=4, horizon=2, x0=[1.5],
              fractions={"train": 0.5, "extra": 0.0, "test": 0.5}, ood_path=str(ood), dtype="float64")
    assert set(ds.split_names) == {"train", "test", "ood"}  # extra 0: no extra split
    for s in ds.split_names:
        td = ds.split(s)
        allv = torch.cat([td["history"].flatten(1), td["future"].flatten(1)], 1)
        spread = allv.max(1).values - allv.min(1).values
        assert (spread < 1).all(), s
        assert (td["x0"] == 1.5).all()
    # per series: rows 0..14 train, 15..29 test, so 15 - 6 + 1 = 10 windows each, from both series
    assert ds.split("train").batch_size[0] == 20 and ds.split("test").batch_size[0] == 20
    assert ds.split("ood").batch_size[0] == 12 - 6 + 1


def test_npz_windows_flat_and_per_split(tmp_path):
    rng = np.random.default_rng(0)
    h, f = rng.standard_normal((40, 6)), rng.standard_normal((40, 3))  # [N, H]: one channel
    np.savez(tmp_path / "w.npz", history=h, future=f)
    ds = make("dataset", "arrays", path=str(tmp_path / "w.npz"), fractions=[0.5, 0.25, 0.25], dtype="float64")
    np.testing.assert_array_equal(ds.split("train")["history"].numpy()[..., 0], h[:20])
    np.testing.assert_array_equal(ds.split("test")["future"].numpy()[..., 0], f[30:])
    np.testing.assert_array_equal(ds.split("extra")["x0"].numpy()[:, 0], h[20:30, -1])
    x0 = rng.standard_normal((10, 2))
    np.savez(tmp_path / "s.npz", train_history=h[:10, :, None], train_future=f[:10, :, None], train_x0=x0,
             test_history=h[10:15, :, None], test_future=f[10:15, :, None], test_x0=x0[:5])
    ds = make("dataset", "arrays", path=str(tmp_path / "s.npz"), history_len=6)
    assert ds.split_names == ("train", "test") and ds.info.state_dim == 2
    np.testing.assert_allclose(ds.split("test")["x0"].numpy(), x0[:5], rtol=1e-6)


@pytest.mark.parametrize("cells, word", [
    ({"load": ["1.0", "", "3.0"] * 10}, "empty, NaN or inf at line(s) [3"),
    ({"load": ["1.0", "nan", "3.0"] * 10}, "'load' is empty, NaN"),
    ({"load": ["1.0", "abc", "3.0"] * 10}, "text that is not a number at line(s) [3"),
])
def test_bad_csv_cells_are_named(tmp_path, cells, word):
    path = tmp_path / "bad.csv"
    path.write_text("load\n" + "\n".join(cells["load"]) + "\n")
    with pytest.raises(InvalidInputError) as e:
        make("dataset", "arrays", path=str(path), history_len=2, horizon=1)
    assert word in str(e.value)


def test_wrong_files_and_arguments_are_named(series, tmp_path):
    path, *_ = series
    with pytest.raises(InvalidInputError, match=r"no column\(s\) \['lod'\]; the header has \['time', 'load', 'temp'\]"):
        make("dataset", "arrays", path=str(path), columns=["lod"], history_len=5, horizon=3)
    with pytest.raises(InvalidInputError, match="does not exist"):
        make("dataset", "arrays", path=str(tmp_path / "none.csv"), history_len=5, horizon=3)
    with pytest.raises(ConfigError, match="needs history_len and horizon"):
        make("dataset", "arrays", path=str(path))
    ds = make("dataset", "arrays", path=str(path), history_len=5, horizon=3, fractions=[0.3, 0.3, 0.4])
    assert ds.split("train").batch_size == ds.split("extra").batch_size  # 30 rows each: Data Added has enough
    with pytest.raises(ConfigError, match="add up to 1"):
        make("dataset", "arrays", path=str(path), history_len=5, horizon=3, fractions=[0.5, 0.2, 0.2])
    with pytest.raises(InvalidInputError, match="get no window"):
        make("dataset", "arrays", path=str(path), history_len=40, horizon=30)
    (tmp_path / "x.txt").write_text("1\n")
    with pytest.raises(ConfigError, match=".npz or .csv"):
        make("dataset", "arrays", path=str(tmp_path / "x.txt"))
    np.savez(tmp_path / "obj.npz", history=np.array([{"a": 1}], dtype=object), future=np.zeros((1, 2)))
    with pytest.raises(InvalidInputError, match="pickle"):
        make("dataset", "arrays", path=str(tmp_path / "obj.npz"))
    np.savez(tmp_path / "rank.npz", history=np.zeros((4, 3, 2, 1)), future=np.zeros((4, 2)))
    with pytest.raises(ShapeError, match=r"\[N, H, p\]"):
        make("dataset", "arrays", path=str(tmp_path / "rank.npz"))
    h = np.zeros((8, 3))
    h[5, 1] = np.nan
    np.savez(tmp_path / "nan.npz", history=h, future=np.zeros((8, 2)))
    with pytest.raises(InvalidInputError, match="NaN or inf in 1 window.*index 5"):
        make("dataset", "arrays", path=str(tmp_path / "nan.npz"))
    np.savez(tmp_path / "len.npz", history=np.zeros((8, 3)), future=np.zeros((8, 2)))
    with pytest.raises(ShapeError, match="history_len=4 was given but the arrays have 3"):
        make("dataset", "arrays", path=str(tmp_path / "len.npz"), history_len=4)
    np.savez(tmp_path / "pq.npz", history=np.zeros((8, 3, 2)), future=np.zeros((8, 2, 1)))
    with pytest.raises(InvalidInputError, match="p = q"):
        make("dataset", "arrays", path=str(tmp_path / "pq.npz"))


def test_gallery_example_08_runs_and_its_numbers_check(monkeypatch, tmp_path):
    """examples/08_own_data.py at the tiny size: windows and results checked by hand."""
    import runpy
    import tempfile
    from pathlib import Path

    import matplotlib.pyplot as plt

    monkeypatch.setenv("ROBUSTGAME_EXAMPLE_SIZE", "tiny")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(plt, "show", lambda *a, **k: None)
    try:
        g = runpy.run_path(str(Path(__file__).resolve().parents[2] / "examples" / "08_own_data.py"),
                           run_name="__main__")
    finally:
        plt.close("all")
    # the CSV read back independently: site, hour, load; three sites of 200 hours
    lines = g["csv_path"].read_text().splitlines()[1:]
    sites = np.array([ln.split(",")[0] for ln in lines])
    load = np.array([float(ln.split(",")[2]) for ln in lines])
    north = load[sites == "north"]
    # 40 % of 200 rows = 80 training rows per site, windows of 36 every 2 rows: 23 per site
    ds = g["ds"]
    assert ds.split("train").batch_size[0] == 3 * 23
    assert ds.split("test").batch_size[0] == 3 * 3  # 40 test rows: starts 0, 2, 4
    np.testing.assert_allclose(ds.split("test")["history"][0, :, 0].numpy(), north[160:184], rtol=1e-6)
    np.testing.assert_allclose(ds.split("test")["x0"][0, 0].item(), north[183], rtol=1e-6)
    results = g["results"]
    assert set(results["schemes"]) == {"original", "data_added", "random", "robust"}
    for row in results["schemes"].values():
        for entry in row.values():
            a = np.asarray(entry["per_sample"])
            assert a.shape == (9,) and np.isfinite(a).all()
            assert entry["mean"] == pytest.approx(a.mean(), rel=1e-12)
    assert (g["out_dir"] / "costs.png").is_file()


def test_a_byte_order_mark_is_no_part_of_the_first_column_name(tmp_path):
    path = tmp_path / "excel.csv"
    path.write_text("load,temp\n" + "\n".join(f"{i % 7},{i % 5}" for i in range(40)) + "\n", encoding="utf-8-sig")
    assert path.read_bytes().startswith(b"\xef\xbb\xbf")
    ds = make("dataset", "arrays", path=str(path), columns=["load"], history_len=3, horizon=2)
    assert ds.channel_names == ["load"]
