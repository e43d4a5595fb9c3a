"""Bad own-data files are named errors, not silent reads or tracebacks (issue 32).

Each test holds a file that the ``arrays`` dataset used to read without a word (or with a
traceback): the error must say what is wrong, where, and what to do.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from robustgame import make
from robustgame.errors import InvalidInputError

ROWS = 60


def _csv(tmp_path, header: str, cells: list[str], name: str = "data.csv"):
    path = tmp_path / name
    path.write_text(header + "\n" + "\n".join(cells) + "\n")
    return str(path)


def _rows(values=None) -> list[str]:
    values = np.sin(np.arange(ROWS) / 3.0) if values is None else values
    return [f"{i},{float(v)!r}" for i, v in enumerate(values)]


def _make(path, **kw):
    return make("dataset", "arrays", path=path, history_len=4, horizon=2, **kw)


def test_a_row_with_an_extra_cell_is_refused_naming_its_line(tmp_path):
    cells = _rows()
    cells[7] += ",5"  # the header's line is 1, so this row is line 9
    with pytest.raises(InvalidInputError) as e:
        _make(_csv(tmp_path, "t,load", cells), columns=["load"])
    msg = str(e.value)
    assert "line(s) [9]" in msg and "more cells than the header's 2" in msg
    assert "remove the extra cells" in msg  # the fix
    # an untouched file of the same shape reads, so the refusal is about that one cell
    assert _make(_csv(tmp_path, "t,load", _rows(), "ok.csv"), columns=["load"]).split("train").batch_size[0] > 0


@pytest.mark.parametrize("header, columns", [("load,load", None), ("load,load", ["load"]), ("t,load,t", ["load"])])
def test_a_column_named_twice_in_the_header_is_refused(tmp_path, header, columns):
    width = header.count(",") + 1
    cells = [",".join([f"{i}.5"] * width) for i in range(ROWS)]
    path = _csv(tmp_path, header, cells)
    twice = "load" if header.startswith("load") else "t"
    with pytest.raises(InvalidInputError) as e:
        _make(path, columns=columns, future_columns=["load"], group_column=None if twice == "load" else "t")
    msg = str(e.value)
    assert f"names column {twice!r} 2 times" in msg and "give every column its own name" in msg


@pytest.mark.parametrize("dtype, value", [("float64", 1e300), ("float64", 2e154), ("float32", 1e30)])
def test_values_whose_squares_overflow_are_refused_naming_the_column(tmp_path, dtype, value):
    values = np.sin(np.arange(ROWS) / 3.0)
    values[12] = value  # line 14
    path = _csv(tmp_path, "t,load", _rows(values))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy overflow warning on the way to the error either
        with pytest.raises(InvalidInputError) as e:
            _make(path, columns=["load"], dtype=dtype)
    msg = str(e.value)
    assert "column 'load'" in msg and "at line 14" in msg and "rescale the column" in msg


@pytest.mark.parametrize("array, where", [("future", "window 3, step 1"), ("x0", "window 3")])
def test_npz_windows_whose_squares_overflow_are_refused_naming_the_window(tmp_path, array, where):
    arrays = {"history": np.ones((10, 4, 1)), "future": np.ones((10, 2, 1)), "x0": np.ones((10, 1))}
    arrays[array][3, -1] = -1e300
    path = tmp_path / "w.npz"
    np.savez(path, **arrays)
    with pytest.raises(InvalidInputError, match=rf"{array} channel 0 holds values too large .* at {where} "):
        make("dataset", "arrays", path=str(path), dtype="float64")


def test_large_but_computable_values_still_give_a_finite_normaliser(tmp_path):
    # below the limit, but squares whose sum over the rows overflows float64 in a plain std
    scale = 1.3e154
    values = scale * np.sin(np.arange(ROWS) / 3.0)
    ds = _make(_csv(tmp_path, "t,load", _rows(values)), columns=["load"], dtype="float64")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow on the way
        norm = ds.normalizer
    h = np.asarray(ds.split("train")["history"]).reshape(-1)
    with np.errstate(over="ignore"):
        assert not np.isfinite(h.std())  # the plain statistic would overflow
    assert torch.isfinite(norm.history_std).all() and torch.isfinite(norm.history_mean).all()
    torch.testing.assert_close(norm.history_std, torch.tensor([(h / scale).std() * scale], dtype=torch.float64),
                               rtol=1e-12, atol=0)
    torch.testing.assert_close(norm.history_mean, torch.tensor([(h / scale).mean() * scale], dtype=torch.float64),
                               rtol=1e-12, atol=0)
