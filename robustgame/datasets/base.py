"""What every dataset shares: :class:`DatasetInfo`, the :class:`Normalizer`, and :class:`ForecastDataset`.

A dataset is a set of named *splits*. Each split is a TensorDict with ``batch_size=[N]`` and
the entries of :mod:`robustgame.keys`:

* ``"history"`` ``[N, H, p]``: the observed past s_H;
* ``"future"``  ``[N, F, q]``: the true future s_F (what the controller tracks);
* ``"x0"``      ``[N, n]``:    the controller's initial state.

All values are in physical units. :attr:`ForecastDataset.normalizer` holds per-channel means
and standard deviations fit on the ``"train"`` split; forecasters and adversaries take them
as ``history_mean`` / ``history_std`` / ``future_mean`` / ``future_std`` and normalise
internally, and the Random training scheme adds its noise in normalised units.

Splits are generated lazily, the first time they are asked for, and kept in memory; datasets
that are slow to generate also keep them on disk (:mod:`robustgame.datasets.cache`).

Subclassing: set :attr:`ForecastDataset.split_names` and :attr:`ForecastDataset.info`, and
implement ``_generate(split) -> dict`` returning float64 numpy arrays ``history``,
``future``, ``x0`` (plus optional per-sample ``meta_*`` arrays). Override
``_cache_params(split)`` to return a JSON-able dict of everything the split depends on to get
an on-disk cache keyed by it; the default (``None``) keeps the split in memory only.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.errors import ConfigError, InvalidInputError, ShapeError

__all__ = ["DatasetInfo", "Normalizer", "ForecastDataset", "split_seed", "resolve_dtype", "check_size"]

#: Standard deviations below this are replaced by 1, so a constant channel normalises to 0
#: instead of dividing by zero (e.g. the ego's relative position at the last history step).
STD_FLOOR = 1e-8


@dataclass(frozen=True)
class DatasetInfo:
    """Sizes and channel meanings of a dataset (the same for all its splits).

    Attributes:
        history_len: H, steps of history.
        in_channels: p, channels of the history.
        horizon: F, steps of future.
        out_channels: q, channels of the future.
        state_dim: n, size of ``x0``.
        adversary_channels: history channels the adversary may change (``None``: all).
        channel_names: names of the p history channels.
        dt: seconds between steps (``None`` for series without a physical clock).
        future_channel_names: names of the q future channels.
        ego_channels: for each future channel, the history channel it continues
            (lane change: the ego car's four channels), or ``None`` if there is no such map.
    """

    history_len: int
    in_channels: int
    horizon: int
    out_channels: int
    state_dim: int
    adversary_channels: list[int] | None
    channel_names: list[str]
    dt: float | None
    future_channel_names: list[str] = field(default_factory=list)
    ego_channels: list[int] | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def check_size(name: str, v: Any) -> int:
    """``v`` as an ``int`` if it is a positive (numpy) integer, else a :class:`ConfigError`."""
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise ConfigError(f"{name} must be a positive integer, got {v!r}.")
    return int(v)


def resolve_dtype(dtype: str | torch.dtype) -> torch.dtype:
    """``"float32"`` / ``"float64"`` (or the torch dtypes) -> torch dtype."""
    table = {"float32": torch.float32, "float64": torch.float64, "double": torch.float64, "float": torch.float32}
    if isinstance(dtype, torch.dtype) and dtype in (torch.float32, torch.float64):
        return dtype
    if isinstance(dtype, str) and dtype in table:
        return table[dtype]
    raise ConfigError(f"dtype must be 'float32' or 'float64' (or the torch dtype), got {dtype!r}.")


def split_seed(seed: int, *words: str | int) -> np.random.SeedSequence:
    """A SeedSequence for ``(seed, *words)``, identical on every machine and Python version.

    Strings are turned into integers with CRC-32 (not Python's ``hash``, which is salted per
    process), so the seed of split ``"test"`` never depends on which splits exist or on the
    order they are generated in.
    """
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}.")
    entropy = [int(seed)]
    for w in words:
        entropy.append(zlib.crc32(w.encode()) if isinstance(w, str) else int(w))
    return np.random.SeedSequence(entropy)


class Normalizer:
    """Per-channel affine normalisation fit on the training split, invertible.

    ``normalize_history(x) = (x - history_mean) / history_std`` over the last axis, and the
    same for futures with ``future_mean`` / ``future_std``. Works on torch tensors (the result
    keeps the input's dtype and device) and on numpy arrays.

    Attributes:
        history_mean, history_std: ``[p]`` tensors.
        future_mean, future_std: ``[q]`` tensors.
    """

    def __init__(self, history_mean, history_std, future_mean, future_std, dtype: torch.dtype = torch.float32):
        parts = {}
        for name, v in (("history_mean", history_mean), ("history_std", history_std),
                        ("future_mean", future_mean), ("future_std", future_std)):
            t = torch.as_tensor(np.asarray(v, dtype=np.float64)).to(dtype)
            if t.ndim != 1:
                raise ShapeError(f"Normalizer {name} must be a vector of per-channel values, got shape "
                                 f"{list(t.shape)}.")
            if not torch.isfinite(t).all():
                raise InvalidInputError(f"Normalizer {name} has NaN or inf entries: {t.tolist()}.")
            parts[name] = t
        for name in ("history_std", "future_std"):
            if (parts[name] <= 0).any():
                raise InvalidInputError(f"Normalizer {name} must be positive, got {parts[name].tolist()}.")
        if parts["history_mean"].shape != parts["history_std"].shape:
            raise ShapeError("Normalizer history_mean and history_std must have the same length.")
        if parts["future_mean"].shape != parts["future_std"].shape:
            raise ShapeError("Normalizer future_mean and future_std must have the same length.")
        self.history_mean = parts["history_mean"]
        self.history_std = parts["history_std"]
        self.future_mean = parts["future_mean"]
        self.future_std = parts["future_std"]

    @classmethod
    def fit(cls, history, future, dtype: torch.dtype = torch.float32) -> "Normalizer":
        """Means and (population) standard deviations per channel over batch and time.

        Args:
            history: ``[N, H, p]``; future: ``[N, F, q]`` (tensors or arrays).
        """
        h = np.asarray(history.detach().cpu().double() if torch.is_tensor(history) else history, dtype=np.float64)
        f = np.asarray(future.detach().cpu().double() if torch.is_tensor(future) else future, dtype=np.float64)
        if h.ndim != 3 or f.ndim != 3:
            raise ShapeError(f"Normalizer.fit expects history [N, H, p] and future [N, F, q], got {h.shape}, "
                             f"{f.shape}.")
        if h.shape[0] == 0:
            raise InvalidInputError("cannot fit a Normalizer on an empty training split (N = 0).")
        hs = h.reshape(-1, h.shape[-1])
        fs = f.reshape(-1, f.shape[-1])

        def scaled(x, stat):
            """``stat(x)`` per channel; where its sums overflow float64 (|values| near 1e154 and
            above), computed on x divided by the channel's largest |value| and scaled back."""
            with np.errstate(over="ignore", invalid="ignore"):
                s = stat(x)
                if np.isfinite(s).all():
                    return s
                scale = np.abs(x).max(axis=0)
                scale = np.where((scale > 0) & np.isfinite(scale), scale, 1.0)
                return stat(x / scale) * scale

        def std(x):
            s = scaled(x, lambda a: a.std(axis=0))
            return np.where(s < STD_FLOOR, 1.0, s)

        def mean(x):
            return scaled(x, lambda a: a.mean(axis=0))

        return cls(mean(hs), std(hs), mean(fs), std(fs), dtype=dtype)

    # -- transforms -------------------------------------------------------------------------
    @staticmethod
    def _affine(x, shift: torch.Tensor, scale: torch.Tensor, inverse: bool, what: str):
        if x.shape[-1] != shift.shape[0]:
            raise ShapeError(f"{what} has {x.shape[-1]} channels (last axis of shape {list(x.shape)}); "
                             f"the normalizer was fit on {shift.shape[0]}.")
        if torch.is_tensor(x):
            m, s = shift.to(device=x.device, dtype=x.dtype), scale.to(device=x.device, dtype=x.dtype)
        else:
            x = np.asarray(x)
            m, s = shift.double().numpy(), scale.double().numpy()
        return x * s + m if inverse else (x - m) / s

    def normalize_history(self, x):
        """``[..., p]`` physical -> normalised."""
        return self._affine(x, self.history_mean, self.history_std, False, "history")

    def denormalize_history(self, x):
        """``[..., p]`` normalised -> physical."""
        return self._affine(x, self.history_mean, self.history_std, True, "history")

    def normalize_future(self, x):
        """``[..., q]`` physical -> normalised."""
        return self._affine(x, self.future_mean, self.future_std, False, "future")

    def denormalize_future(self, x):
        """``[..., q]`` normalised -> physical."""
        return self._affine(x, self.future_mean, self.future_std, True, "future")

    # -- (de)serialisation --------------------------------------------------------------------
    def as_kwargs(self) -> dict[str, list[float]]:
        """``history_mean=..., history_std=..., future_mean=..., future_std=...`` as lists,
        ready to pass to ``make("forecaster", ...)`` / ``make("adversary", ...)``."""
        return {k: getattr(self, k).tolist() for k in ("history_mean", "history_std", "future_mean", "future_std")}

    def to_arrays(self) -> dict[str, np.ndarray]:
        names = ("history_mean", "history_std", "future_mean", "future_std")
        return {k: getattr(self, k).double().numpy() for k in names}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], dtype: torch.dtype = torch.float32) -> "Normalizer":
        return cls(arrays["history_mean"], arrays["history_std"], arrays["future_mean"], arrays["future_std"], dtype)

    def __repr__(self) -> str:
        return (f"Normalizer(history_mean={self.history_mean.tolist()}, history_std={self.history_std.tolist()}, "
                f"future_mean={self.future_mean.tolist()}, future_std={self.future_std.tolist()})")


class ForecastDataset:
    """Base class: lazy named splits, each a TensorDict ``{history, future, x0}`` with ``batch_size=[N]``.

    Args:
        seed: non-negative integer; every split derives its own seed from it and its name.
        dtype: ``"float32"`` or ``"float64"``: the dtype of the returned tensors (generation
            itself is in float64).
        cache_dir: where slow datasets keep generated splits (``None``: the default cache
            directory, ``$ROBUSTGAME_CACHE`` or ``~/.cache/robustgame``). Datasets that
            generate in milliseconds ignore it.
        cache: ``False`` never reads or writes the disk cache.
    """

    #: names accepted by :meth:`split`
    split_names: tuple[str, ...] = ()
    #: the registered name (used in cache file names and messages)
    name: str = "dataset"

    def __init__(self, seed: int = 0, dtype: str | torch.dtype = "float32", cache_dir: str | Path | None = None,
                 cache: bool = True) -> None:
        split_seed(seed)  # validates
        self.seed = int(seed)
        self.dtype = resolve_dtype(dtype)
        self.cache_dir = cache_dir
        self.cache = bool(cache)
        self._splits: dict[str, TensorDict] = {}
        self._meta: dict[str, dict[str, np.ndarray]] = {}
        self._normalizer: Normalizer | None = None
        #: seconds spent generating (not loading) each split in this process
        self.generation_seconds: dict[str, float] = {}

    # -- the public interface ---------------------------------------------------------------
    @property
    def info(self) -> DatasetInfo:  # pragma: no cover - every subclass sets it
        raise NotImplementedError

    def split(self, name: str) -> TensorDict:
        """The split ``name`` as a TensorDict ``{history [N,H,p], future [N,F,q], x0 [N,n]}``.

        Generated (or read from the disk cache) on first access, then kept in memory. The
        returned TensorDict is a copy: changing it does not change the dataset.
        """
        self._check_split(name)
        if name not in self._splits:
            self._load_or_generate(name)
        return self._splits[name].clone()

    def metadata(self, name: str) -> dict[str, np.ndarray]:
        """Per-sample and per-split side information of a split (numpy arrays), e.g. for plots."""
        self._check_split(name)
        if name not in self._splits:
            self._load_or_generate(name)
        return {k: v.copy() for k, v in self._meta[name].items()}

    @property
    def normalizer(self) -> Normalizer:
        """Per-channel mean/std fit on the ``"train"`` split (generates it if needed)."""
        if self._normalizer is None:
            arrays = None
            store = self._store()
            params = self._cache_params("train") if store is not None else None
            if params is not None:
                arrays = store.load_normalizer(self.name, params)
            if arrays is not None:
                self._normalizer = Normalizer.from_arrays(arrays, self.dtype)
            else:
                td = self.split("train")
                self._normalizer = Normalizer.fit(td[keys.HISTORY], td[keys.FUTURE], self.dtype)
                if params is not None:
                    store.save_normalizer(self.name, params, self._normalizer.to_arrays())
        return self._normalizer

    def __repr__(self) -> str:
        i = self.info
        return (f"{type(self).__name__}(seed={self.seed}, splits={self.split_names}, H={i.history_len}, "
                f"p={i.in_channels}, F={i.horizon}, q={i.out_channels}, n={i.state_dim}, dtype={self.dtype})")

    # -- subclass hooks -----------------------------------------------------------------------
    def _generate(self, split: str) -> dict[str, np.ndarray]:  # pragma: no cover - abstract
        raise NotImplementedError

    def _cache_params(self, split: str) -> dict[str, Any] | None:
        """Everything a split depends on (JSON-able), or ``None`` for no disk cache."""
        return None

    # -- machinery ----------------------------------------------------------------------------
    def _check_split(self, name: str) -> None:
        if name not in self.split_names:
            raise ConfigError(f"{self.name} has no split {name!r}; splits: {', '.join(self.split_names)}.")

    def _store(self):
        if not self.cache:
            return None
        from robustgame.datasets.cache import DiskCache

        return DiskCache(self.cache_dir)

    def _load_or_generate(self, name: str) -> None:
        store = self._store()
        params = self._cache_params(name) if store is not None else None
        arrays = store.load(self.name, name, params) if params is not None else None
        if arrays is None:
            t0 = time.perf_counter()
            arrays = self._generate(name)
            self.generation_seconds[name] = time.perf_counter() - t0
            arrays.setdefault("meta_generation_seconds", np.asarray(self.generation_seconds[name]))
            if params is not None:
                store.save(self.name, name, params, arrays)
        self._splits[name] = self._to_tensordict(name, arrays)
        self._meta[name] = {k[len("meta_"):]: np.asarray(v) for k, v in arrays.items() if k.startswith("meta_")}

    def _to_tensordict(self, split: str, arrays: Mapping[str, np.ndarray]) -> TensorDict:
        i = self.info
        expected = {keys.HISTORY: (i.history_len, i.in_channels), keys.FUTURE: (i.horizon, i.out_channels),
                    keys.X0: (i.state_dim,)}
        out = {}
        n = None
        for key, tail in expected.items():
            a = np.asarray(arrays[key], dtype=np.float64)
            if a.ndim != len(tail) + 1 or a.shape[1:] != tail:
                raise ShapeError(f"{self.name} split {split!r}: {key} has shape {list(a.shape)}, expected [N, "
                                 f"{', '.join(map(str, tail))}] (this is a bug in the dataset or a stale cache).")
            if not np.isfinite(a).all():
                raise InvalidInputError(f"{self.name} split {split!r}: {key} contains NaN or inf.")
            n = a.shape[0] if n is None else n
            if a.shape[0] != n:
                raise ShapeError(f"{self.name} split {split!r}: {key} has {a.shape[0]} samples, others have {n}.")
            out[key] = torch.from_numpy(np.ascontiguousarray(a)).to(self.dtype)
        return TensorDict(out, batch_size=[n])
