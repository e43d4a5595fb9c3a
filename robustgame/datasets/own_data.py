"""Your own data: windows from a ``.npz`` file, or series from a ``.csv`` file (dataset ``"arrays"``).

Two kinds of file (chosen by the suffix):

* ``.csv`` with a header row: one or more series in named columns, one row per time step
  (oldest first). ``columns`` are the history channels (default: every column but
  ``group_column``), ``future_columns`` the channels the controller tracks (default:
  ``columns``). Each series is cut, in time order, into a ``"train"``, ``"extra"`` and
  ``"test"`` segment by ``fractions``, and each segment into windows of ``history_len +
  horizon`` rows every ``stride`` rows; no window crosses a segment, so no test value is
  seen in training. ``group_column`` names a column that labels separate series (rows of one
  series must be contiguous); windows never cross two series.
* ``.npz`` holding ready windows: ``history [N, H, p]`` (or ``[N, H]`` for one channel),
  ``future [N, F, q]`` (or ``[N, F]``) and optionally ``x0 [N, n]``, divided in order into
  ``"train"``/``"extra"``/``"test"`` by ``fractions``; or per-split arrays ``train_history``,
  ``train_future``, ``train_x0``, ``test_history``, ... (then ``fractions`` is not used).

``x0`` (the controller's initial state) is, unless the ``.npz`` gives it: ``"last"`` (the
default), the last history step of the future channels (so n = q), or a number / list of
numbers for every sample (as the ARIMA dataset's ``x0 = 1``).

``ood_path`` (optional) names a second file of the same kind and columns: all its windows
form the ``"ood"`` split (e.g. a later period, or another site). Without it there is no
``"ood"`` split: leave ``ood`` out of ``evaluation.conditions``. With ``fractions`` giving
``extra`` 0, there is no ``"extra"`` split: leave ``data_added`` out of ``schemes.run``.

Normalisation and the checks are the other datasets': per-channel means and stds fit on
``"train"`` (:class:`~robustgame.datasets.base.Normalizer`), and every split is checked for
shape and finiteness. Files are read as data only (``np.load(allow_pickle=False)``, the
``csv`` module) and completely when the dataset is made, so a wrong file fails at once.

Example::

    >>> ds = make("dataset", "arrays", path="load.csv", columns=["load"], history_len=24, horizon=12)
    >>> ds.split("train")["history"].shape      # [N, 24, 1]
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from robustgame.datasets.base import DatasetInfo, ForecastDataset, check_size
from robustgame.errors import ConfigError, InvalidInputError, ShapeError
from robustgame.registry import register

__all__ = ["ArraysDataset", "read_csv_columns"]

SEGMENTS = ("train", "extra", "test")


def read_csv_columns(path: Path, names: Sequence[str] | None, group_column: str | None
                     ) -> tuple[list[str], np.ndarray, np.ndarray | None]:
    """``(column names, values [T, c] float64, groups [T] or None)`` of a CSV file with a header.

    ``names=None`` reads every column but ``group_column``. Empty cells and ``nan`` are errors
    (naming the column and rows), and so is text in a numeric column.
    """
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:  # -sig: a byte-order mark is no part of the header
            rows = list(csv.reader(f))
    except UnicodeDecodeError:
        raise InvalidInputError(f"{path}: not a UTF-8 text CSV file.") from None
    while rows and not any(c.strip() for c in rows[-1]):  # trailing blank lines; a blank line inside is a gap
        rows.pop()
    if len(rows) < 2:
        raise InvalidInputError(f"{path}: needs a header row and at least one row of values, got {len(rows)} row(s).")
    header = [h.strip() for h in rows[0]]
    if names is None:
        names = [h for h in header if h != group_column]
    else:
        names = [names] if isinstance(names, str) else list(names)
    wanted = list(names) + ([group_column] if group_column else [])
    missing = [n for n in wanted if n not in header]
    if missing:
        raise InvalidInputError(f"{path}: no column(s) {missing}; the header has {header}.")
    for n in dict.fromkeys(wanted):  # a name given twice would silently read its first column only
        at = [i + 1 for i, h in enumerate(header) if h == n]
        if len(at) > 1:
            raise InvalidInputError(f"{path}: the header names column {n!r} {len(at)} times (columns {at} of "
                                    f"{header}), so which one to read is ambiguous; give every column its own "
                                    f"name in the header row.")
    idx = [header.index(n) for n in names]
    body = rows[1:]
    body = [r if r else [""] * len(header) for r in body]  # a blank line: every cell missing (named below)
    short = [i + 2 for i, r in enumerate(body) if len(r) < len(header)]
    if short:
        raise InvalidInputError(f"{path}: row(s) at line(s) {short[:5]}{' ...' if len(short) > 5 else ''} have "
                                f"fewer cells than the header's {len(header)}; fill the missing cells.")
    long = [i + 2 for i, r in enumerate(body) if len(r) > len(header)]
    if long:  # an extra cell shifts nothing here but says the row is not what the header describes
        first = body[long[0] - 2]
        raise InvalidInputError(f"{path}: row(s) at line(s) {long[:5]}{' ...' if len(long) > 5 else ''} have more "
                                f"cells than the header's {len(header)} (line {long[0]} has {len(first)}: "
                                f"{first!r}); remove the extra cells (a stray delimiter or trailing comma), quote "
                                f"values that contain a comma, or name the extra column in the header.")
    values = np.empty((len(body), len(idx)))
    for j, (name, c) in enumerate(zip(names, idx)):
        bad_text, bad_nan = [], []
        for i, r in enumerate(body):
            cell = r[c].strip()
            try:
                v = float(cell)
            except ValueError:
                (bad_nan if cell == "" else bad_text).append(i + 2)
                continue
            if not math.isfinite(v):
                bad_nan.append(i + 2)
            values[i, j] = v
        if bad_text:
            raise InvalidInputError(f"{path}: column {name!r} holds text that is not a number at line(s) "
                                    f"{bad_text[:5]}{' ...' if len(bad_text) > 5 else ''}.")
        if bad_nan:
            raise InvalidInputError(f"{path}: column {name!r} is empty, NaN or inf at line(s) {bad_nan[:5]}"
                                    f"{' ...' if len(bad_nan) > 5 else ''} ({len(bad_nan)} in all); fill or drop "
                                    f"those rows first.")
    groups = None
    if group_column:
        groups = np.asarray([r[header.index(group_column)].strip() for r in body])
    return list(names), values, groups


def magnitude_limit(dtype: torch.dtype) -> float:
    """The largest |value| the datasets take in ``dtype``: the square root of its largest finite
    number, so that squares (the normaliser's variance, the quadratic tracking cost) stay finite."""
    return math.sqrt(torch.finfo(dtype).max)


def _check_magnitude(v: np.ndarray, dtype: torch.dtype, what, where, unit: str) -> None:
    """Refuse values of ``v`` (finite, 1-D) above :func:`magnitude_limit` in ``dtype``: naming
    ``what(i)`` and ``where(i)`` of the first one (``i`` its index) and the fix."""
    limit = magnitude_limit(dtype)
    big = np.abs(v) > limit
    if not big.any():
        return
    i = int(np.flatnonzero(big)[0])
    name = str(dtype).replace("torch.", "")
    other = "" if dtype == torch.float64 else (f", or make the dataset with dtype='float64' (which takes "
                                                 f"|values| up to {magnitude_limit(torch.float64):.3g})")
    raise InvalidInputError(f"{what(i)} holds values too large to compute with in {name}: {v[i]:.3g} at {where(i)} "
                            f"({int(big.sum())} value(s) beyond {limit:.3g}). Training squares the values (variances, "
                            f"the quadratic control cost), and in {name} a square beyond {torch.finfo(dtype).max:.3g} "
                            f"overflows to inf; rescale the {unit} (e.g. other units: divide it by a power of ten) "
                            f"so that every |value| is below {limit:.3g}{other}.")


def _windows(series: np.ndarray, H: int, F: int, stride: int) -> np.ndarray:
    """``[K, H+F, c]`` windows of a ``[T, c]`` series, every ``stride`` steps."""
    T = series.shape[0]
    starts = range(0, T - H - F + 1, stride)
    return np.stack([series[s:s + H + F] for s in starts]) if T >= H + F else np.empty((0, H + F, series.shape[1]))


@register("dataset", "arrays")
class ArraysDataset(ForecastDataset):
    """Windows of your own data from a ``.npz`` or ``.csv`` file (module docstring).

    Args:
        seed, dtype, cache_dir, cache: see :class:`~robustgame.datasets.base.ForecastDataset`
            (the splits are read, not drawn, so ``seed`` changes nothing here).
        path: the ``.npz`` or ``.csv`` file.
        history_len, horizon: H and F. Required for a CSV; for a ``.npz`` they are read from
            the arrays (and, if given, must agree).
        columns: CSV history channels (default: all but ``group_column``).
        future_columns: CSV channels of the future (default: ``columns``).
        group_column: CSV column labelling separate series (``None``: one series).
        stride: CSV rows between the starts of consecutive windows (1).
        fractions: shares of ``train``, ``extra``, ``test`` (``{"train": 0.4, "extra": 0.4,
            "test": 0.2}``, or a list of three in that order). Equal ``train`` and ``extra``
            shares give equally many windows (segment lengths are rounded down alike), so the
            Data Added scheme finds as many fresh windows as it adds by default.
        x0: ``"last"``, or a number / list of ``n`` numbers (used where the file has no x0).
        ood_path: a second file whose windows are the ``"ood"`` split.
        dt: seconds between steps (for plots; ``None``: no physical clock).
        adversary_columns: history channels the adversary may change (``None``: all).

    Raises:
        InvalidInputError: a missing file, column or array; NaN/inf or text in the data;
            a series too short for one window in some split.
        ShapeError: arrays of the wrong rank or with disagreeing sizes.
        ConfigError: a bad argument (unknown suffix, fractions that do not add up to 1, ...).
    """

    name = "arrays"

    def __init__(self, seed: int = 0, dtype="float32", cache_dir=None, cache: bool = True, *,
                 path: str | Path, history_len: int | None = None, horizon: int | None = None,
                 columns: Sequence[str] | None = None, future_columns: Sequence[str] | None = None,
                 group_column: str | None = None, stride: int = 1,
                 fractions: Mapping[str, float] | Sequence[float] = (0.4, 0.4, 0.2),
                 x0: str | float | Sequence[float] = "last", ood_path: str | Path | None = None,
                 dt: float | None = None, adversary_columns: Sequence[str] | None = None) -> None:
        super().__init__(seed=seed, dtype=dtype, cache_dir=cache_dir, cache=cache)
        self.path = Path(path)
        self.stride = check_size("stride", stride)
        self.fractions = self._check_fractions(fractions)
        self.x0_spec = self._check_x0(x0)
        self.group_column = group_column
        self.dt = None if dt is None else float(dt)
        self._H = None if history_len is None else check_size("history_len", history_len)
        self._F = None if horizon is None else check_size("horizon", horizon)
        self._columns, self._future_columns = columns, future_columns
        self._data = self._read(self.path, split_into_segments=True)
        if ood_path is not None:
            self._data.update({"ood": self._read(Path(ood_path), split_into_segments=False)["all"]})
        self.split_names = tuple(s for s in ("train", "test", "ood", "extra") if s in self._data)
        n = {k: v["history"].shape[0] for k, v in self._data.items()}
        empty = [k for k, v in n.items() if v == 0 and (k != "extra" or self.fractions["extra"] > 0)]
        if empty:
            raise InvalidInputError(f"{self.path}: split(s) {empty} get no window of history_len + horizon = "
                                    f"{self._H + self._F} steps (windows per split: {n}); use a longer series, "
                                    f"shorter windows, or other fractions.")
        if self._data.get("extra") is not None and n.get("extra") == 0:
            del self._data["extra"]
            self.split_names = tuple(s for s in self.split_names if s != "extra")
        names = self.channel_names
        if adversary_columns is None:
            self._adv = None
        else:
            unknown = [c for c in adversary_columns if c not in names]
            if unknown:
                raise ConfigError(f"adversary_columns {unknown} are not history channels {names}.")
            self._adv = [names.index(c) for c in adversary_columns]

    # -- arguments ---------------------------------------------------------------------------
    @staticmethod
    def _check_fractions(fr) -> dict[str, float]:
        if isinstance(fr, Mapping):
            unknown = set(fr) - set(SEGMENTS)
            if unknown:
                raise ConfigError(f"fractions has unknown split(s) {sorted(unknown)}; use {list(SEGMENTS)}.")
            out = {k: float(fr.get(k, 0.0)) for k in SEGMENTS}
        else:
            vals = list(fr)
            if len(vals) != 3:
                raise ConfigError(f"fractions must be three shares (train, extra, test), got {fr!r}.")
            out = dict(zip(SEGMENTS, map(float, vals)))
        if any(not math.isfinite(v) or v < 0 for v in out.values()) or out["train"] <= 0 or out["test"] <= 0:
            raise ConfigError(f"fractions must be finite and non-negative with train, test > 0, got {out}.")
        if abs(sum(out.values()) - 1.0) > 1e-9:
            raise ConfigError(f"fractions must add up to 1, got {out} (sum {sum(out.values()):g}).")
        return out

    @staticmethod
    def _check_x0(x0):
        if isinstance(x0, str):
            if x0 != "last":
                raise ConfigError(f"x0 must be 'last' or numbers, got {x0!r}.")
            return x0
        v = np.atleast_1d(np.asarray(x0, dtype=np.float64))
        if v.ndim != 1 or not np.isfinite(v).all():
            raise ConfigError(f"x0 must be 'last', a finite number or a list of them, got {x0!r}.")
        return v

    def _cut(self, a: np.ndarray, n: int) -> list[np.ndarray]:
        """``a[:n]`` in order into train, extra, test: floor(share * n) rows each for train and
        extra (so equal shares give equal lengths), the rest for test."""
        n_train = int(np.floor(self.fractions["train"] * n + 1e-9))
        n_extra = int(np.floor(self.fractions["extra"] * n + 1e-9))
        return [a[:n_train], a[n_train:n_train + n_extra], a[n_train + n_extra:n]]

    # -- reading -------------------------------------------------------------------------------
    def _read(self, path: Path, split_into_segments: bool) -> dict[str, dict[str, np.ndarray]]:
        if not path.is_file():
            raise InvalidInputError(f"dataset 'arrays': file {str(path)!r} does not exist.")
        suffix = path.suffix.lower()
        if suffix == ".csv":
            return self._read_csv(path, split_into_segments)
        if suffix == ".npz":
            return self._read_npz(path, split_into_segments)
        raise ConfigError(f"dataset 'arrays' reads .npz or .csv files, got {path.name!r}.")

    def _read_csv(self, path: Path, split_into_segments: bool):
        if self._H is None or self._F is None:
            raise ConfigError("dataset 'arrays' needs history_len and horizon to cut a CSV file into windows.")
        H, F = self._H, self._F
        fut_names = self._future_columns
        names, values, groups = read_csv_columns(path, self._columns, self.group_column)
        if fut_names is None:
            fut_names = names
        fut_names = [fut_names] if isinstance(fut_names, str) else list(fut_names)
        _, fut_values, _ = read_csv_columns(path, fut_names, None) if fut_names != names else (None, values, None)
        for cols, vals in ((names, values), (fut_names, fut_values)):
            for j, name in enumerate(cols):
                _check_magnitude(vals[:, j], self.dtype, lambda i, name=name: f"{path}: column {name!r}",
                                 lambda i: f"line {i + 2}", "column")
        self._set_channels(names, fut_names)
        both = np.concatenate([values, fut_values], axis=1)
        p = values.shape[1]
        if groups is None:
            series = [both]
        else:
            change = np.flatnonzero(groups[1:] != groups[:-1]) + 1
            labels = [groups[i] for i in np.r_[0, change]]
            if len(set(labels)) != len(labels):
                raise InvalidInputError(f"{path}: the rows of each {self.group_column!r} value must be contiguous.")
            series = np.split(both, change)
        parts: dict[str, list[np.ndarray]] = {}
        for s in series:
            if split_into_segments:
                segs = dict(zip(SEGMENTS, self._cut(s, s.shape[0])))
            else:
                segs = {"all": s}
            for k, seg in segs.items():
                parts.setdefault(k, []).append(_windows(seg, H, F, self.stride))
        out = {}
        for k, ws in parts.items():
            w = np.concatenate(ws)
            x0 = w[:, H - 1, p:] if isinstance(self.x0_spec, str) else np.broadcast_to(self.x0_spec, (w.shape[0], self.x0_spec.size))
            out[k] = {"history": w[:, :H, :p], "future": w[:, H:, p:], "x0": np.array(x0)}
        return out

    def _read_npz(self, path: Path, split_into_segments: bool):
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except ValueError as exc:  # object arrays need pickle: refused
            raise InvalidInputError(f"{path}: cannot be read without pickle ({exc}); save plain numeric arrays.") \
                from None
        except (OSError, EOFError) as exc:
            raise InvalidInputError(f"{path}: not a readable .npz file ({exc}).") from None
        if "history" in arrays:
            groups = {"all": {k: arrays[k] for k in ("history", "future", "x0") if k in arrays}}
        else:
            groups = {}
            for k in ("train", "extra", "test", "all"):
                if f"{k}_history" in arrays:
                    groups[k] = {e: arrays[f"{k}_{e}"] for e in ("history", "future", "x0") if f"{k}_{e}" in arrays}
            if not {"train", "test"} <= set(groups) and split_into_segments:
                raise InvalidInputError(f"{path}: needs arrays 'history' and 'future' (split by fractions), or "
                                        f"per-split 'train_history', 'train_future', 'test_history', ...; it has "
                                        f"{sorted(arrays)}.")
            if not split_into_segments and "all" not in groups:  # an OoD file may use its own split names
                groups = {"all": {e: np.concatenate([g[e] for g in groups.values()]) for e in ("history", "future")}}
        out = {}
        for k, g in groups.items():
            if "future" not in g:
                raise InvalidInputError(f"{path}: has {k if k != 'all' else ''}history but no matching future array.")
            out[k] = self._check_windows(path, k, g)
        if "all" in out and split_into_segments:
            allw = out.pop("all")
            n = allw["history"].shape[0]
            cut = {e: self._cut(a, n) for e, a in allw.items()}
            out = {s: {e: cut[e][i] for e in allw} for i, s in enumerate(SEGMENTS)}
        h, f = next(iter(out.values()))["history"], next(iter(out.values()))["future"]
        names = [str(c) for c in arrays["channel_names"]] if "channel_names" in arrays else \
            [f"s{i}" for i in range(h.shape[2])]
        if "future_channel_names" in arrays:
            fut = [str(c) for c in arrays["future_channel_names"]]
        else:  # with as many channels, the future continues the history channel for channel
            fut = names if f.shape[2] == h.shape[2] else [f"f{i}" for i in range(f.shape[2])]
        if len(names) != h.shape[2] or len(fut) != f.shape[2]:
            raise ShapeError(f"{path}: channel_names has {len(names)} names for p = {h.shape[2]} and "
                             f"future_channel_names {len(fut)} for q = {f.shape[2]}.")
        self._set_channels(names, fut)
        return out

    def _check_windows(self, path: Path, split: str, g: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        where = f"{path}" + (f" ({split})" if split != "all" else "")
        h, f = (np.asarray(g[e]) for e in ("history", "future"))
        for name, a in (("history", h), ("future", f)):
            if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
                raise InvalidInputError(f"{where}: {name} must hold real numbers, got dtype {a.dtype}.")
        h = h[..., None] if h.ndim == 2 else h
        f = f[..., None] if f.ndim == 2 else f
        if h.ndim != 3 or f.ndim != 3:
            raise ShapeError(f"{where}: history must be [N, H, p] (or [N, H]) and future [N, F, q] (or [N, F]), "
                             f"got {list(np.shape(g['history']))} and {list(np.shape(g['future']))}.")
        if h.shape[0] != f.shape[0]:
            raise ShapeError(f"{where}: history has {h.shape[0]} windows but future has {f.shape[0]}.")
        for name, given, got in (("history_len", self._H, h.shape[1]), ("horizon", self._F, f.shape[1])):
            if given is not None and given != got:
                raise ShapeError(f"{where}: {name}={given} was given but the arrays have {got} steps.")
        self._H, self._F = h.shape[1], f.shape[1]
        h, f = h.astype(np.float64), f.astype(np.float64)
        if "x0" in g:
            x0 = np.asarray(g["x0"], dtype=np.float64)
            x0 = x0[:, None] if x0.ndim == 1 else x0
            if x0.ndim != 2 or x0.shape[0] != h.shape[0]:
                raise ShapeError(f"{where}: x0 must be [N, n] with N = {h.shape[0]}, got {list(x0.shape)}.")
        elif isinstance(self.x0_spec, str):
            if h.shape[2] != f.shape[2]:
                raise InvalidInputError(f"{where}: has no x0 array, and x0='last' needs the history's channels to be "
                                        f"the future's (p = q), got p = {h.shape[2]}, q = {f.shape[2]}; save an x0 "
                                        f"array or give x0 as numbers.")
            x0 = h[:, -1, :]
        else:
            x0 = np.broadcast_to(self.x0_spec, (h.shape[0], self.x0_spec.size)).copy()
        for name, a in (("history", h), ("future", f), ("x0", x0)):
            bad = ~np.isfinite(a).reshape(a.shape[0], -1).all(axis=1)
            if bad.any():
                raise InvalidInputError(f"{where}: {name} has NaN or inf in {int(bad.sum())} window(s), the first at "
                                        f"index {int(np.flatnonzero(bad)[0])}; drop or fill them first.")
        for name, a in (("history", h), ("future", f), ("x0", x0[:, None, :])):
            for c in range(a.shape[2]):
                _check_magnitude(a[:, :, c].reshape(-1), self.dtype,
                                 lambda i, name=name, c=c: f"{where}: {name} channel {c}",
                                 lambda i, a=a: f"window {i // a.shape[1]}" + (f", step {i % a.shape[1]}"
                                                                               if a.shape[1] > 1 else ""),
                                 "channel")
        return {"history": h, "future": f, "x0": x0}

    def _set_channels(self, names: list[str], future_names: list[str]) -> None:
        if hasattr(self, "_names") and (self._names, self._future_names) != (names, future_names):
            raise ShapeError(f"the ood file's channels {names} -> {future_names} differ from the main file's "
                             f"{self._names} -> {self._future_names}.")
        self._names, self._future_names = names, future_names

    # -- the dataset interface -----------------------------------------------------------------
    @property
    def channel_names(self) -> list[str]:
        return list(self._names)

    @property
    def info(self) -> DatasetInfo:
        some = self._data["train"]
        ego = [self._names.index(c) for c in self._future_names] if set(self._future_names) <= set(self._names) \
            else None
        return DatasetInfo(history_len=self._H, in_channels=some["history"].shape[2], horizon=self._F,
                           out_channels=some["future"].shape[2], state_dim=some["x0"].shape[1],
                           adversary_channels=self._adv, channel_names=self.channel_names, dt=self.dt,
                           future_channel_names=list(self._future_names), ego_channels=ego)

    def _generate(self, split: str) -> dict[str, Any]:
        d = self._data[split]
        return {k: np.array(v) for k, v in d.items()}
