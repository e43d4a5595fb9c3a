"""highD-format loader, on small recordings of analytic lane swaps written by the test itself."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from highd_fixture import swap, write_recording
from robustgame import make
from robustgame.errors import ConfigError, InvalidInputError


def expected_window(motion, t0, ego, H=20, F=20, dt=0.1):
    """The window the loader should cut, from the closed form: [H, 8], [F, 4] in the ego-lane frame."""
    t = t0 + dt * np.arange(H + F)
    S = motion(t)
    if ego == 2:  # the other car as ego: same frame, its own lane (py = -4) becomes py = 0
        S = S[::-1].copy()
        S[..., 1] += 4.0
    S[..., 0] -= S[0, H - 1, 0]
    return np.concatenate([S[0, :H], S[1, :H]], -1), S[0, H:]


@pytest.fixture()
def folder(tmp_path):
    motions = {1: swap(), 2: swap(v_ego=30, v_other=31, gap=-6.0, t_ego=4.0, t_other=2.8, d_ego=2.4),
               3: swap(v_ego=24, v_other=23, gap=3.0, t_ego=3.2, t_other=5.0)}
    for rec, m in motions.items():
        write_recording(tmp_path / "data", rec, m)
    return tmp_path, motions


def test_round_trip_against_the_closed_form(folder):
    root, motions = folder
    ds = make("dataset", "highd", root=root, dtype="float64", fractions=(1.0, 0.0, 0.0))
    td = ds.split("train")
    m = ds.metadata("train")
    assert td.batch_size == torch.Size([6])  # both cars of every swap give a sample
    assert sorted(zip(m["recording"], m["ego"])) == [(r, e) for r in (1, 2, 3) for e in (1, 2)]
    assert torch.equal(td["x0"], td["history"][:, -1, :4])
    for j in range(6):
        # highD frames count from 1: frame k is the fixture's time (k - 1) / 25 s
        h, f = expected_window(motions[int(m["recording"][j])], m["t0"][j] - 1 / 25, int(m["ego"][j]))
        # linear interpolation of 25 Hz samples onto 0.1 s: error <= (0.04 s)^2 / 8 * max|y''|, about
        # 1e-3 m for py and 4e-3 m/s for vy (whose second derivative is up to ~17 m/s^3 here)
        np.testing.assert_allclose(td["history"][j].numpy(), h, atol=5e-3)
        np.testing.assert_allclose(td["future"][j].numpy(), f, atol=5e-3)
        assert np.abs(td["history"][j].numpy()[:, [1, 5]] - h[:, [1, 5]]).max() < 1.5e-3
        assert 3 <= m["ego_cross"][j] <= 17
    assert ds.info.adversary_channels == [4, 5, 6, 7] and ds.info.dt == 0.1
    assert ds.split("ood").batch_size == torch.Size([0])


def test_direction_one_is_the_mirror_image(tmp_path):
    m = swap()
    write_recording(tmp_path / "a", 1, m, direction=2)
    write_recording(tmp_path / "b", 1, m, direction=1)
    a = make("dataset", "highd", root=tmp_path / "a", fractions=(1.0, 0.0, 0.0), dtype="float64")
    b = make("dataset", "highd", root=tmp_path / "b", fractions=(1.0, 0.0, 0.0), dtype="float64")
    torch.testing.assert_close(a.split("train")["history"], b.split("train")["history"], atol=1e-9, rtol=0)
    torch.testing.assert_close(a.split("train")["future"], b.split("train")["future"], atol=1e-9, rtol=0)


def test_speed_split_and_fractions(tmp_path):
    for rec in range(1, 5):
        write_recording(tmp_path, rec, swap(v_ego=25 + rec, v_other=25 + rec))
    for rec in range(5, 7):
        write_recording(tmp_path, rec, swap(v_ego=38 + rec, v_other=39 + rec))
    ds = make("dataset", "highd", root=tmp_path, seed=1)
    sizes = {s: ds.split(s).batch_size[0] for s in ds.split_names}
    assert sizes == {"train": 5, "test": 2, "extra": 1, "ood": 4}  # 8 in-distribution windows at 0.6/0.2/0.2
    assert ds.split("ood")["history"][..., [2, 6]].min() > 35.0
    assert ds.split("train")["history"][..., [2, 3, 6, 7]].abs().max() <= 35.0
    assert set(ds.metadata("ood")["recording"].tolist()) == {5, 6}
    again = make("dataset", "highd", root=tmp_path, seed=1)
    assert torch.equal(again.split("test")["history"], ds.split("test")["history"])


def test_require_swap_false_pairs_with_the_car_in_the_target_lane(tmp_path):
    # the other car never changes lanes: no swap, but the ego's change is still an interaction
    write_recording(tmp_path, 1, swap(t_other=1e6))
    with pytest.raises(InvalidInputError, match="no usable pair.*Try require_swap=False"):
        make("dataset", "highd", root=tmp_path).split("train")
    ds = make("dataset", "highd", root=tmp_path, require_swap=False, fractions=(1.0, 0.0, 0.0))
    assert ds.split("train").batch_size == torch.Size([1])
    assert ds.metadata("train")["other"].tolist() == [2]


def test_missing_column_and_file(tmp_path):
    write_recording(tmp_path, 1, swap(), drop_column="laneId")
    with pytest.raises(InvalidInputError, match=r"01_tracks.csv lacks the column\(s\) \['laneId'\]"):
        make("dataset", "highd", root=tmp_path)
    (tmp_path / "01_tracks.csv").unlink()
    write_recording(tmp_path / "x", 2, swap())
    (tmp_path / "x" / "02_tracksMeta.csv").unlink()
    with pytest.raises(InvalidInputError, match="02_tracksMeta.csv' is missing"):
        make("dataset", "highd", root=tmp_path / "x")
    with pytest.raises(InvalidInputError, match="not a directory"):
        make("dataset", "highd", root=tmp_path / "nowhere")
    with pytest.raises(InvalidInputError, match="no highD recordings"):
        make("dataset", "highd", root=tmp_path)
    with pytest.raises(ConfigError, match="needs root="):
        make("dataset", "highd")


def test_wrong_units(tmp_path):
    write_recording(tmp_path / "kmh", 1, swap(), velocity_scale=3.6)
    with pytest.raises(InvalidInputError, match="look like km/h"):
        make("dataset", "highd", root=tmp_path / "kmh").split("train")
    write_recording(tmp_path / "fps", 1, swap())
    p = tmp_path / "fps" / "01_recordingMeta.csv"
    meta = pd.read_csv(p)
    meta["frameRate"] = 10  # the tracks were written at 25 Hz
    meta.to_csv(p, index=False)
    with pytest.raises(InvalidInputError, match="check frameRate"):
        make("dataset", "highd", root=tmp_path / "fps").split("train")


def test_no_usable_pair(tmp_path):
    # nobody changes lanes at all
    write_recording(tmp_path, 1, swap(t_ego=1e6, t_other=1e6))
    with pytest.raises(InvalidInputError, match="no usable pair.*0 lane changes"):
        make("dataset", "highd", root=tmp_path, require_swap=False).split("test")


def test_bad_arguments(tmp_path):
    write_recording(tmp_path, 1, swap())
    with pytest.raises(ConfigError, match="fractions"):
        make("dataset", "highd", root=tmp_path, fractions=(0.5, 0.5, 0.5))
    with pytest.raises(InvalidInputError, match=r"recordings \[7\] not found"):
        make("dataset", "highd", root=tmp_path, recordings=[7])


# -- bad files: named errors, and counted warnings for what is dropped (issue 16) -------------------
def _two_swaps(root):
    write_recording(root, 1, swap())
    write_recording(root, 2, swap(v_ego=30, v_other=31, gap=-6.0, t_ego=4.0, t_other=2.8, d_ego=2.4))
    return root


def _edit_tracks(root, fn, rec=1):
    p = root / f"{rec:02d}_tracks.csv"
    pd.DataFrame(fn(pd.read_csv(p))).to_csv(p, index=False)


def _n_train(root):
    return int(make("dataset", "highd", root=root, fractions=(1.0, 0.0, 0.0)).split("train").batch_size[0])


def _set_nan(columns):
    def fn(t):
        t[columns] = t[columns].astype(float)
        t.loc[(t.id == 1) & (t.frame == 100), columns] = np.nan  # inside the ego's first window
        return t
    return fn


@pytest.mark.parametrize("columns", [["x"], ["yVelocity"], ["leftFollowingId", "rightPrecedingId", "precedingId",
                                                              "followingId", "leftPrecedingId", "leftAlongsideId",
                                                              "rightAlongsideId", "rightFollowingId"]])
def test_windows_with_nan_are_dropped_with_a_warning_that_counts_them(tmp_path, columns):
    root = _two_swaps(tmp_path)
    assert _n_train(root) == 4
    if "x" not in columns and "yVelocity" not in columns:
        def fn(t):  # a neighbour id missing at every frame of car 1: its lane change has no known partner
            t[columns] = t[columns].astype(float)
            t.loc[t.id == 1, columns] = np.nan
            return t
    else:
        fn = _set_nan(columns)
    _edit_tracks(root, fn)
    with pytest.warns(RuntimeWarning, match=r"dropped 1 of 4 lane changes .*NaN.*3 windows remain"):
        assert _n_train(root) == 3


def test_conflicting_duplicate_frames_are_refused_and_exact_copies_dropped(tmp_path):
    root = _two_swaps(tmp_path)
    _edit_tracks(root, lambda t: pd.concat([t, t[(t.id == 2) & (t.frame == 50)]]))
    assert _n_train(root) == 4  # an exact copy of a row changes nothing

    def clash(t):
        r = t[(t.id == 2) & (t.frame == 50)].copy()
        r["x"] += 3.0
        return pd.concat([t, r])

    _edit_tracks(root, clash)
    with pytest.raises(InvalidInputError, match="vehicle 2 has 2 rows that disagree for the same frame.*frame 50"):
        _n_train(root)


@pytest.mark.parametrize("suffix", ["tracks", "tracksMeta", "recordingMeta"])
@pytest.mark.parametrize("content, match", [(b"", "is empty"), (b"\n  \n", "is empty"),
                                            (bytes(range(256)) * 8, "is binary"),
                                            (b"HEADER\n\xff\xfe\xfa\xe9,1\n", "is not a readable CSV file")])
def test_empty_binary_and_undecodable_files_get_named_errors(tmp_path, suffix, content, match):
    root = _two_swaps(tmp_path)
    p = root / f"01_{suffix}.csv"
    p.write_bytes(content.replace(b"HEADER", p.read_bytes().splitlines()[0]))
    with pytest.raises(InvalidInputError, match=f"01_{suffix}.csv {match}"):
        _n_train(root)


@pytest.mark.parametrize("suffix, column, line", [("tracks", "x", 7), ("tracks", "laneId", 7),
                                                  ("tracksMeta", "drivingDirection", 2),
                                                  ("recordingMeta", "frameRate", 2)])
def test_text_in_a_numeric_column_is_named(tmp_path, suffix, column, line):
    root = _two_swaps(tmp_path)
    p = root / f"01_{suffix}.csv"
    t = pd.read_csv(p)
    t[column] = t[column].astype(object)
    t.loc[line - 2, column] = "abc"
    t.to_csv(p, index=False)
    with pytest.raises(InvalidInputError, match=f"01_{suffix}.csv: column '{column}' must hold numbers, but line "
                                                f"{line} has 'abc'"):
        _n_train(root)
