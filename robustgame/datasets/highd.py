"""A loader for real highway tracks in the highD format (for users who have the data).

highD (ika, RWTH Aachen) cannot be shipped or downloaded here: it needs an application and
is free for non-commercial use only. Users who have it point ``root`` at the folder that
holds ``NN_tracks.csv``, ``NN_tracksMeta.csv`` and ``NN_recordingMeta.csv`` (or at its parent
with a ``data/`` folder). The loader finds pairs of cars whose lane changes interact and cuts
them into the same windows as the ``lane_change`` dataset: history ``[N, 20, 8]`` (ego px, py,
vx, vy, then the other car's), future ``[N, 20, 4]`` (ego), x0 ``[N, 4]`` (ego at the last
history step), 0.1 s steps, x forward and y to the left.

Columns read (names as in the official highD tools; other columns are ignored):

* ``NN_tracks.csv``: ``frame, id, x, y, width, height, xVelocity, yVelocity, laneId`` and the
  neighbour ids ``precedingId, followingId, leftPrecedingId, leftAlongsideId,
  leftFollowingId, rightPrecedingId, rightAlongsideId, rightFollowingId`` (0 = none).
  ``x, y`` are the bounding box's upper-left corner in image coordinates (y points *down*),
  ``width`` is the box's extent along x and ``height`` along y; velocities are in m/s.
* ``NN_tracksMeta.csv``: ``id, class, drivingDirection, numLaneChanges``.
  ``drivingDirection`` 1: upper lanes, driving towards -x; 2: lower lanes, towards +x.
* ``NN_recordingMeta.csv``: ``frameRate`` (25 Hz in highD) and ``upperLaneMarkings``,
  ``lowerLaneMarkings`` (``;``-separated image y of the lane markings).

Conversion: the centre is ``(x + width/2, y + height/2)``; direction 2 maps to
``(px, py, vx, vy) = (xc, -yc, xVelocity, -yVelocity)`` and direction 1 to
``(-xc, yc, -xVelocity, yVelocity)``, so every car drives towards +px with py to its left.
Tracks are resampled to ``dt`` by linear interpolation (25 Hz has no integer stride to
10 Hz). py is measured from the centre of the ego's lane at the window's first step (from the
lane markings), px from the ego at the last history step (as in ``lane_change``).

Pairs: for every car of the chosen ``classes`` and every change of its ``laneId`` (the frame
its centre crosses the marking), the partner is the nearest vehicle (in x) among its
neighbour columns just before the change that either also changes lanes from the ego's
target lane to its origin lane within ``swap_window_s`` (``require_swap=True``, the default: a
lane *swap*, as in the paper; swaps are rare in naturalistic traffic) or, with
``require_swap=False``, is in the target lane (any interacting lane change). The window puts
the ego's crossing ``k`` steps into the future, k uniform on ``crossing_step``.

Splits: windows where every |vx|, |vy| of both cars is <= ``v_max`` (35 m/s) are shuffled
(seeded) and divided into ``"train"``, ``"test"`` and ``"extra"`` by ``fractions``; windows where
every vx of both cars is > ``v_max`` form ``"ood"``; the rest are dropped.

Errors: a missing file or column, velocities that look like km/h (or disagree with the
motion of x given ``frameRate``), and files without a single usable pair raise
:class:`~robustgame.errors.InvalidInputError` saying which and why.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from robustgame.datasets.base import DatasetInfo, ForecastDataset, split_seed
from robustgame.datasets.lane_change import CHANNEL_NAMES, cut_window
from robustgame.errors import ConfigError, InvalidInputError
from robustgame.registry import register

__all__ = ["HighDDataset", "TRACKS_COLUMNS", "NEIGHBOUR_COLUMNS", "META_COLUMNS", "RECORDING_COLUMNS",
           "find_recordings"]

NEIGHBOUR_COLUMNS = ["precedingId", "followingId", "leftPrecedingId", "leftAlongsideId", "leftFollowingId",
                     "rightPrecedingId", "rightAlongsideId", "rightFollowingId"]
TRACKS_COLUMNS = ["frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity", "laneId"] + NEIGHBOUR_COLUMNS
META_COLUMNS = ["id", "class", "drivingDirection", "numLaneChanges"]
RECORDING_COLUMNS = ["frameRate", "upperLaneMarkings", "lowerLaneMarkings"]

_KMH = 3.6


def find_recordings(root: str | Path) -> tuple[Path, list[int]]:
    """The folder holding ``NN_tracks.csv`` files under ``root`` (itself or ``root/data``) and the NNs."""
    root = Path(root).expanduser()
    if not root.is_dir():
        raise InvalidInputError(f"highD root {str(root)!r} is not a directory; pass the folder holding "
                                f"NN_tracks.csv, NN_tracksMeta.csv and NN_recordingMeta.csv (or its parent).")
    for d in (root, root / "data"):
        names = (re.fullmatch(r"(\d+)_tracks\.csv", p.name) for p in d.glob("*_tracks.csv"))
        recs = sorted(int(m.group(1)) for m in names if m)
        if recs:
            return d, recs
    raise InvalidInputError(f"no highD recordings (files named NN_tracks.csv) in {str(root)!r} or its data/ folder.")


#: Columns that must hold numbers (text there is an error, not a silent conversion).
_NUMERIC = {"tracks": [c for c in TRACKS_COLUMNS], "tracksMeta": ["id", "drivingDirection", "numLaneChanges"],
            "recordingMeta": ["frameRate"]}


def _parse_csv(path: Path, **kwargs):
    """``pandas.read_csv`` with named errors for empty, binary and malformed files."""
    from robustgame._optional import require

    pd = require("pandas", "the highd dataset")

    if not path.exists():
        raise InvalidInputError(f"highD file {str(path)!r} is missing; every recording needs NN_tracks.csv, "
                                f"NN_tracksMeta.csv and NN_recordingMeta.csv.")
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if not head.strip():
        raise InvalidInputError(f"highD file {path.name} is empty; it needs a header row and data rows.")
    if b"\x00" in head:
        raise InvalidInputError(f"highD file {path.name} is binary, not a CSV text file; is it a highD recording?")
    try:
        return pd.read_csv(path, **kwargs)
    except (UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InvalidInputError(f"highD file {path.name} is not a readable CSV file ({type(exc).__name__}: "
                                f"{str(exc).splitlines()[0][:200]}); is it a highD recording?") from None


def _read_csv(path: Path, required: Sequence[str], numeric: Sequence[str] = ()):
    df = _parse_csv(path)
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise InvalidInputError(f"{path.name} lacks the column(s) {missing} that the highD loader needs "
                                f"(required: {list(required)}); is it a highD-format file?")
    if len(df) == 0:
        raise InvalidInputError(f"{path.name} has no rows.")
    import pandas as pd

    for c in numeric:
        if pd.api.types.is_numeric_dtype(df[c]):
            continue
        as_num = pd.to_numeric(df[c], errors="coerce")
        bad = df[c].notna() & as_num.isna()
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0])
            raise InvalidInputError(f"{path.name}: column {c!r} must hold numbers, but line {row + 2} has "
                                    f"{df[c].iloc[row]!r} ({int(bad.sum())} non-numeric in all).")
        df[c] = as_num
    return df


def _check_duplicate_frames(tracks, path: Path):
    """Drop exact copies of a row; refuse two different rows for one vehicle and frame."""
    key = ["id", "frame"]
    if not tracks.duplicated(key).any():
        return tracks
    tracks = tracks.drop_duplicates(subset=TRACKS_COLUMNS)
    clash = tracks.duplicated(key, keep=False)
    if clash.any():
        first = tracks[clash].sort_values(key).iloc[0]
        raise InvalidInputError(f"{path.name}: vehicle {int(first['id'])} has {int(clash.sum())} rows that disagree "
                                f"for the same frame (first: frame {int(first['frame'])}); one row per vehicle and "
                                f"frame is expected.")
    return tracks


def _markings(value: Any, path: Path, column: str) -> np.ndarray:
    try:
        m = np.array(sorted(float(v) for v in str(value).split(";") if v.strip() != ""))
    except ValueError:
        raise InvalidInputError(f"{path.name}: {column} must be ';'-separated numbers, got {value!r}.") from None
    return m


class _Track:
    """One vehicle: frames, states in the driving frame, lane ids, neighbour ids, image y."""

    __slots__ = ("frames", "states", "lanes", "neighbours", "x", "direction", "yc_image")

    def __init__(self, g, direction: int) -> None:
        g = g.sort_values("frame")
        self.frames = g["frame"].to_numpy(np.int64)
        xc = g["x"].to_numpy(float) + g["width"].to_numpy(float) / 2
        yc = g["y"].to_numpy(float) + g["height"].to_numpy(float) / 2
        vx, vy = g["xVelocity"].to_numpy(float), g["yVelocity"].to_numpy(float)
        if direction == 2:
            self.states = np.stack([xc, -yc, vx, -vy], axis=1)
        elif direction == 1:
            self.states = np.stack([-xc, yc, -vx, vy], axis=1)
        else:
            raise InvalidInputError(f"drivingDirection must be 1 or 2, got {direction!r}.")
        self.states += 0.0  # no -0.0
        # floats, so a NaN (a gap in the file) is seen and counted rather than cast to garbage
        self.lanes = g["laneId"].to_numpy(float)
        self.neighbours = g[NEIGHBOUR_COLUMNS].to_numpy(float)
        self.x = xc
        self.yc_image = yc
        self.direction = direction

    def row(self, frame: int) -> int | None:
        i = int(np.searchsorted(self.frames, frame))
        return i if i < len(self.frames) and self.frames[i] == frame else None


def _check_units(tracks, fps: float, path: Path) -> None:
    """Velocities must be m/s and agree with the motion of x at ``frameRate``."""
    v = np.abs(tracks["xVelocity"].to_numpy(float))
    med_v = float(np.nanmedian(v))
    g = tracks.sort_values(["id", "frame"])
    same = (g["id"].to_numpy()[1:] == g["id"].to_numpy()[:-1]) & (np.diff(g["frame"].to_numpy()) == 1)
    dx = np.abs(np.diff(g["x"].to_numpy(float)))[same] * fps
    moving = dx > 1.0
    if moving.sum() >= 10:
        ratio = float(np.nanmedian(np.abs(g["xVelocity"].to_numpy(float)[1:][same][moving])) / np.median(dx[moving]))
        if 0.85 * _KMH < ratio < 1.15 * _KMH:
            raise InvalidInputError(
                f"{path.name}: xVelocity is {ratio:.2f}x the speed at which x moves (frameRate {fps:g} Hz): the "
                f"velocities look like km/h; highD uses m/s. Divide xVelocity and yVelocity by 3.6.")
        if not 0.8 < ratio < 1.25:
            raise InvalidInputError(
                f"{path.name}: xVelocity is {ratio:.2f}x the speed at which x moves at frameRate {fps:g} Hz; check "
                f"frameRate in recordingMeta.csv and that x is in metres and xVelocity in m/s.")
    elif med_v > 70.0:  # 252 km/h: implausible in m/s, typical highway speeds in km/h
        raise InvalidInputError(f"{path.name}: the median |xVelocity| is {med_v:.1f}, implausible in m/s: the "
                                f"velocities look like km/h; highD uses m/s. Divide them by 3.6.")


def _resample(frames: np.ndarray, states: np.ndarray, fps: float, t: np.ndarray) -> np.ndarray:
    tf = frames / fps
    return np.stack([np.interp(t, tf, states[:, j]) for j in range(states.shape[1])], axis=1)


@register("dataset", "highd")
class HighDDataset(ForecastDataset):
    """Lane-change pairs from highD-format track files (module docstring).

    Args:
        seed, dtype, cache_dir, cache: see :class:`~robustgame.datasets.base.ForecastDataset`
            (reading the CSV files is fast; nothing is cached on disk).
        root: folder with the ``NN_*.csv`` files, or its parent holding ``data/``.
        recordings: recording numbers to read (default: all found).
        history_len, horizon, dt: H, F (20, 20) and the step (0.1 s).
        crossing_step: (lo, hi): the ego's lane crossing lies this many steps into the future.
        v_max: in-distribution / OoD speed threshold (35 m/s).
        require_swap: pair only cars that swap lanes with each other (True).
        swap_window_s: how close in time the partner's opposite lane change must be (5 s).
        classes: vehicle classes used as ego (``("Car",)``; case-insensitive).
        fractions: shares of in-distribution windows for train, test, extra (0.6, 0.2, 0.2).
        relative_x: px from the ego's px at the last history step (True).
    """

    name = "highd"

    def __init__(self, seed: int = 0, dtype="float32", cache_dir=None, cache: bool = True, *,
                 root: str | Path | None = None, recordings: Sequence[int] | None = None, history_len: int = 20,
                 horizon: int = 20, dt: float = 0.1, crossing_step: Sequence[int] = (3, 17), v_max: float = 35.0,
                 require_swap: bool = True, swap_window_s: float = 5.0, classes: Sequence[str] = ("Car",),
                 fractions: Sequence[float] = (0.6, 0.2, 0.2), relative_x: bool = True) -> None:
        super().__init__(seed=seed, dtype=dtype, cache_dir=cache_dir, cache=cache)
        if root is None:
            raise ConfigError("the highd dataset needs root=<folder with NN_tracks.csv, NN_tracksMeta.csv and "
                              "NN_recordingMeta.csv> (highD cannot be shipped; see the module docstring).")
        self.data_dir, found = find_recordings(root)
        if recordings is None:
            self.recordings = found
        else:
            self.recordings = [int(r) for r in recordings]
            absent = [r for r in self.recordings if r not in found]
            if absent:
                raise InvalidInputError(f"recordings {absent} not found in {str(self.data_dir)!r} (found {found}).")
        for nm, v in (("history_len", history_len), ("horizon", horizon)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{nm} must be a positive integer, got {v!r}.")
        self.history_len, self.horizon = history_len, horizon
        if not dt > 0:
            raise ConfigError(f"dt must be positive, got {dt!r}.")
        self.dt = float(dt)
        lo, hi = (int(v) for v in crossing_step)
        if not (-history_len <= lo <= hi < horizon):
            raise ConfigError(f"crossing_step must satisfy -history_len <= lo <= hi < horizon, got {crossing_step!r}.")
        self.crossing_step = (lo, hi)
        self.v_max = float(v_max)
        self.require_swap = bool(require_swap)
        self.swap_window_s = float(swap_window_s)
        self.classes = {str(c).lower() for c in classes}
        fr = [float(f) for f in fractions]
        if len(fr) != 3 or any(f < 0 for f in fr) or abs(sum(fr) - 1.0) > 1e-6:
            raise ConfigError(f"fractions must be three non-negative shares (train, test, extra) summing to 1, got "
                              f"{fractions!r}.")
        self.fractions = fr
        self.relative_x = bool(relative_x)
        self.split_names = ("train", "test", "ood", "extra")
        self._all: dict[str, dict[str, np.ndarray]] | None = None
        # check every file's columns now (header only), so a wrong folder fails at make()
        for r in self.recordings:
            for suffix, cols in (("tracks", TRACKS_COLUMNS), ("tracksMeta", META_COLUMNS),
                                 ("recordingMeta", RECORDING_COLUMNS)):
                p = self.data_dir / f"{r:02d}_{suffix}.csv"
                if not p.exists():
                    raise InvalidInputError(f"highD file {str(p)!r} is missing; every recording needs NN_tracks.csv, "
                                            f"NN_tracksMeta.csv and NN_recordingMeta.csv.")
                header = list(_parse_csv(p, nrows=0).columns)
                missing = [c for c in cols if c not in header]
                if missing:
                    raise InvalidInputError(f"{p.name} lacks the column(s) {missing} that the highD loader needs "
                                            f"(required: {cols}); is it a highD-format file?")

    @property
    def info(self) -> DatasetInfo:
        return DatasetInfo(history_len=self.history_len, in_channels=8, horizon=self.horizon, out_channels=4,
                           state_dim=4, adversary_channels=[4, 5, 6, 7], channel_names=list(CHANNEL_NAMES),
                           dt=self.dt, future_channel_names=list(CHANNEL_NAMES[:4]), ego_channels=[0, 1, 2, 3])

    # -- reading --------------------------------------------------------------------------------
    def _recording_windows(self, rec: int, counts: dict[str, int]) -> list[dict[str, Any]]:
        d = self.data_dir
        tracks_path = d / f"{rec:02d}_tracks.csv"
        tracks = _read_csv(tracks_path, TRACKS_COLUMNS, _NUMERIC["tracks"])
        if tracks[["id", "frame"]].isna().any().any():
            raise InvalidInputError(f"{tracks_path.name}: some rows have no id or frame; every row needs both.")
        tracks = _check_duplicate_frames(tracks, tracks_path)
        meta = _read_csv(d / f"{rec:02d}_tracksMeta.csv", META_COLUMNS, _NUMERIC["tracksMeta"]).set_index("id")
        rmeta_path = d / f"{rec:02d}_recordingMeta.csv"
        rmeta = _read_csv(rmeta_path, RECORDING_COLUMNS, _NUMERIC["recordingMeta"]).iloc[0]
        fps = float(rmeta["frameRate"])
        if not (np.isfinite(fps) and fps > 0):
            raise InvalidInputError(f"{rmeta_path.name}: frameRate must be positive, got {rmeta['frameRate']!r}.")
        markings = {1: _markings(rmeta["upperLaneMarkings"], rmeta_path, "upperLaneMarkings"),
                    2: _markings(rmeta["lowerLaneMarkings"], rmeta_path, "lowerLaneMarkings")}
        _check_units(tracks, fps, d / f"{rec:02d}_tracks.csv")
        unknown = sorted(set(tracks["id"].unique()) - set(meta.index))
        if unknown:
            raise InvalidInputError(f"{rec:02d}_tracks.csv has track ids {unknown[:5]} missing from "
                                    f"{rec:02d}_tracksMeta.csv.")
        by_id = {int(i): _Track(g, int(meta.loc[i, "drivingDirection"])) for i, g in tracks.groupby("id")}
        H, F, dt = self.history_len, self.horizon, self.dt
        lo, hi = self.crossing_step
        pre, post = (H + hi + 2) * dt, (F - lo + 2) * dt
        out = []
        for ego_id, ego in by_id.items():
            m = meta.loc[ego_id]
            if int(m["numLaneChanges"]) < 1 or str(m["class"]).lower() not in self.classes:
                continue
            known = np.isfinite(ego.lanes)
            for k in np.flatnonzero((np.diff(ego.lanes) != 0) & known[1:] & known[:-1]):
                counts["lane_changes"] += 1
                if not np.isfinite(ego.neighbours[k]).all():
                    counts["nan"] += 1
                    continue
                f_lc, f_before = int(ego.frames[k + 1]), int(ego.frames[k])
                old, new = ego.lanes[k], ego.lanes[k + 1]
                best, best_d = None, np.inf
                for cand in {int(c) for c in ego.neighbours[k] if c > 0}:
                    other = by_id.get(cand)
                    if other is None or other.direction != ego.direction:
                        continue
                    j = other.row(f_before)
                    if j is None:
                        continue
                    if self.require_swap:
                        ch = np.flatnonzero((other.lanes[:-1] == new) & (other.lanes[1:] == old))
                        ok = ch.size > 0 and np.min(np.abs(other.frames[ch + 1] - f_lc)) <= self.swap_window_s * fps
                    else:
                        ok = other.lanes[j] == new
                    dist = abs(other.x[j] - ego.x[k])
                    if ok and dist < best_d:
                        best, best_d = cand, dist
                if best is None:
                    counts["no_partner"] += 1
                    continue
                other = by_id[best]
                f0 = max(ego.frames[0], other.frames[0], f_lc - pre * fps)
                f1 = min(ego.frames[-1], other.frames[-1], f_lc + post * fps)
                t = np.arange(f0 / fps, f1 / fps + 1e-9, dt)
                if len(t) < H + F:
                    counts["too_short"] += 1
                    continue
                S = np.stack([_resample(ego.frames, ego.states, fps, t), _resample(other.frames, other.states, fps, t)])
                c = int(np.searchsorted(t, f_lc / fps - 1e-9))  # first step at or after the crossing frame
                rng = np.random.default_rng(split_seed(self.seed, "highd", rec, ego_id, f_lc))
                kk = int(rng.integers(lo, hi + 1))
                start = int(np.clip(c - H - kk, 0, len(t) - H - F))
                if not 0 <= c - start - H < F:
                    counts["too_short"] += 1
                    continue
                win = S[:, start:start + H + F]
                if not np.isfinite(win).all():
                    counts["nan"] += 1  # a NaN position or velocity of either car inside the window
                    continue
                if np.abs(win[..., 2:]).max() <= self.v_max:
                    label = "in"
                elif win[..., 2].min() > self.v_max:
                    label = "ood"
                else:
                    counts["mixed_speed"] += 1
                    continue
                # centre of the ego's lane at the window's first step, from the lane markings
                yc0 = float(np.interp(t[start], ego.frames / fps, ego.yc_image))
                mk = markings[ego.direction]
                i = int(np.searchsorted(mk, yc0))
                if 0 < i < len(mk):
                    centre_img = 0.5 * (mk[i - 1] + mk[i])
                    centre = -centre_img if ego.direction == 2 else centre_img
                else:  # markings missing or the car outside them: use its own position
                    centre = float(win[0, 0, 1])
                hist, fut, x0 = cut_window(S, start, H, F, lane_centre=centre, relative_x=self.relative_x)
                if not (np.isfinite(hist).all() and np.isfinite(fut).all() and np.isfinite(x0).all()):
                    counts["nan"] += 1  # a NaN position at the window's start (the lane centre)
                    continue
                out.append({"history": hist, "future": fut, "x0": x0, "label": label, "recording": rec,
                            "ego": ego_id, "other": best, "frame": f_lc, "ego_cross": c - start - H,
                            "t0": float(t[start])})
        return out

    def _load(self) -> dict[str, dict[str, np.ndarray]]:
        if self._all is not None:
            return self._all
        counts = {"lane_changes": 0, "no_partner": 0, "too_short": 0, "mixed_speed": 0, "nan": 0}
        windows = []
        for rec in self.recordings:
            windows += self._recording_windows(rec, counts)
        if not windows:
            why = (f"require_swap=True needs the partner to change lanes the opposite way within "
                   f"{self.swap_window_s:g} s" if self.require_swap else "no neighbour in the target lane")
            raise InvalidInputError(
                f"no usable pair in {str(self.data_dir)!r} (recordings {self.recordings}): {counts['lane_changes']} "
                f"lane changes of {sorted(self.classes)}; {counts['no_partner']} without a partner "
                f"({why}), "
                f"{counts['too_short']} with under {(self.history_len + self.horizon) * self.dt:g} s of joint track "
                f"around the change, {counts['mixed_speed']} neither all <= {self.v_max:g} m/s nor all > "
                f"{self.v_max:g} m/s, {counts['nan']} with NaN in the tracks."
                + (" Try require_swap=False." if self.require_swap else ""))
        if counts["nan"]:
            warnings.warn(f"highD: dropped {counts['nan']} of {counts['lane_changes']} lane changes in "
                          f"{str(self.data_dir)!r} because the tracks file has NaN there (a position or velocity of "
                          f"either car inside the window, or a neighbour id at the change); {len(windows)} windows "
                          f"remain.", RuntimeWarning, stacklevel=3)
        windows.sort(key=lambda w: (w["recording"], w["ego"], w["frame"]))
        ind = [w for w in windows if w["label"] == "in"]
        perm = np.random.default_rng(split_seed(self.seed, "highd", "assign")).permutation(len(ind))
        n_tr = int(round(self.fractions[0] * len(ind)))
        n_te = int(round(self.fractions[1] * len(ind)))
        parts = {"train": [ind[i] for i in perm[:n_tr]], "test": [ind[i] for i in perm[n_tr:n_tr + n_te]],
                 "extra": [ind[i] for i in perm[n_tr + n_te:]], "ood": [w for w in windows if w["label"] == "ood"]}
        H, F = self.history_len, self.horizon
        self._all = {}
        for name, ws in parts.items():
            arr = {"history": np.zeros((0, H, 8)), "future": np.zeros((0, F, 4)), "x0": np.zeros((0, 4))}
            if ws:
                arr = {k: np.stack([w[k] for w in ws]) for k in ("history", "future", "x0")}
            for k in ("recording", "ego", "other", "frame", "ego_cross"):
                arr[f"meta_{k}"] = np.asarray([w[k] for w in ws], dtype=np.int64)
            # time (s, frame / frameRate) of each window's first history step in its recording
            arr["meta_t0"] = np.asarray([w["t0"] for w in ws], dtype=np.float64)
            for k, v in counts.items():
                arr[f"meta_{k}"] = np.asarray(v)
            self._all[name] = arr
        return self._all

    def _generate(self, split: str) -> dict[str, np.ndarray]:
        return dict(self._load()[split])
