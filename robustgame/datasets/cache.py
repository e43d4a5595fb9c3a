"""An on-disk cache for generated dataset splits, keyed by a hash of their parameters.

Each split is one ``.npz`` file named ``<dataset>-<split>-<key>.npz``, where ``<key>`` is the
start of the SHA-256 of the JSON of every parameter the split depends on (sizes, seed,
simulator settings, generator version). A change of any parameter therefore names another
file and the split is regenerated; nothing is ever overwritten with different data. The
normalisation statistics fit on a training split sit beside it in
``<dataset>-train-<key>.normalizer.npz``, and a ``.json`` with the parameters in readable
form sits beside each file.

Safety:

* writes go to a temporary file in the same directory, are flushed and fsync'ed, then
  renamed over the target with :func:`os.replace` (atomic on POSIX and Windows), so an
  interrupted generation leaves either no file or the old one, never a truncated one;
* reads use ``np.load(allow_pickle=False)``: a cache file can hold arrays only, never code;
* a file that fails to load, whose stored parameters differ from the requested ones, or
  whose arrays do not match the SHA-256 stored beside them (an edited, added or removed
  array, or a file of an older format without one), is treated as missing (with a warning)
  and regenerated.

The directory is ``cache_dir`` if given, else ``$ROBUSTGAME_CACHE``, else
``~/.cache/robustgame``.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from robustgame.atomic_io import atomic_path, atomic_write_text

__all__ = ["DiskCache", "default_cache_dir", "params_key", "content_hash", "atomic_savez", "atomic_write_text"]

_PARAMS_ENTRY = "__params__"
_HASH_ENTRY = "__sha256__"


def content_hash(arrays: Mapping[str, np.ndarray]) -> str:
    """SHA-256 of every array's name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(json.dumps([k, a.dtype.str, list(a.shape)]).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def default_cache_dir() -> Path:
    """``$ROBUSTGAME_CACHE`` if set, else ``~/.cache/robustgame``."""
    env = os.environ.get("ROBUSTGAME_CACHE", "")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "robustgame"


def _canonical(params: Mapping[str, Any]) -> str:
    try:
        return json.dumps(params, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"cache parameters must be JSON-serialisable numbers, strings, lists and dicts: {exc}") from exc


def params_key(params: Mapping[str, Any], length: int = 16) -> str:
    """The first ``length`` hex digits of the SHA-256 of the canonical JSON of ``params``."""
    return hashlib.sha256(_canonical(params).encode()).hexdigest()[:length]


def atomic_savez(path: str | Path, arrays: Mapping[str, np.ndarray]) -> None:
    """``np.savez(path, **arrays)`` through a temporary file and an atomic rename."""
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    for k, v in arrays.items():
        if v.dtype == object:
            raise TypeError(f"array {k!r} has dtype object; only plain numeric/string arrays can be cached.")
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:  # a file object: savez adds no ".npz"
        np.savez(fh, **arrays)


def _savez_checked(path: Path, arrays: Mapping[str, np.ndarray], full: Mapping[str, Any]) -> None:
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    for k in (_PARAMS_ENTRY, _HASH_ENTRY):
        if k in arrays:
            raise ValueError(f"{k!r} is a reserved name in cache files")
    atomic_savez(path, {**arrays, _PARAMS_ENTRY: np.asarray(_canonical(full)),
                        _HASH_ENTRY: np.asarray(content_hash(arrays))})


class DiskCache:
    """Generated splits on disk, one ``.npz`` per (dataset, split, parameters)."""

    def __init__(self, cache_dir: str | Path | None = None) -> None:
        self.root = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()

    def path(self, dataset: str, split: str, params: Mapping[str, Any], suffix: str = ".npz") -> Path:
        full = {"dataset": dataset, "split": split, **params}
        return self.root / f"{dataset}-{split}-{params_key(full)}{suffix}"

    def _read(self, path: Path, params: Mapping[str, Any], split: str, dataset: str) -> dict[str, np.ndarray] | None:
        if not path.exists():
            return None
        expected = _canonical({"dataset": dataset, "split": split, **params})
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except Exception as exc:  # truncated or foreign file: regenerate rather than fail
            warnings.warn(f"ignoring unreadable cache file {path} ({type(exc).__name__}: {exc}); regenerating.",
                          RuntimeWarning, stacklevel=3)
            return None
        stored = arrays.pop(_PARAMS_ENTRY, None)
        digest = arrays.pop(_HASH_ENTRY, None)
        if stored is None or str(stored) != expected:
            warnings.warn(f"cache file {path} was written for other parameters; regenerating.", RuntimeWarning,
                          stacklevel=3)
            return None
        if digest is None or str(digest) != content_hash(arrays):
            warnings.warn(f"cache file {path} does not match its stored content hash (its arrays were changed, "
                          f"added or removed, or it predates content hashes); regenerating.", RuntimeWarning,
                          stacklevel=3)
            return None
        return arrays

    def _write(self, path: Path, params: Mapping[str, Any], split: str, dataset: str,
               arrays: Mapping[str, np.ndarray]) -> None:
        full = {"dataset": dataset, "split": split, **params}
        _savez_checked(path, arrays, full)
        atomic_write_text(path.with_suffix(".json"), json.dumps(full, sort_keys=True, indent=1) + "\n")

    def load(self, dataset: str, split: str, params: Mapping[str, Any]) -> dict[str, np.ndarray] | None:
        """The cached arrays of a split, or ``None`` if absent, unreadable or stale."""
        return self._read(self.path(dataset, split, params), params, split, dataset)

    def save(self, dataset: str, split: str, params: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Path:
        path = self.path(dataset, split, params)
        self._write(path, params, split, dataset, arrays)
        return path

    def load_normalizer(self, dataset: str, params: Mapping[str, Any]) -> dict[str, np.ndarray] | None:
        """Normalisation statistics stored beside the training split with ``params``."""
        return self._read(self.path(dataset, "train", params, ".normalizer.npz"), params, "train", dataset)

    def save_normalizer(self, dataset: str, params: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Path:
        path = self.path(dataset, "train", params, ".normalizer.npz")
        _savez_checked(path, arrays, {"dataset": dataset, "split": "train", **params})
        return path
