"""Checkpoints and random-number-generator states (and the atomic writes the runner uses).

Every file the runner writes goes through :mod:`robustgame.atomic_io` (a temporary name in the
same directory, renamed over the target), so an interrupted run never leaves a half-written
file. Checkpoints hold tensors, numbers, strings, lists and dicts only
and are read back with ``torch.load(weights_only=True)``: loading one never executes code.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from robustgame.atomic_io import atomic_path, atomic_write_json, atomic_write_text
from robustgame.errors import CorruptFileError

__all__ = [
    "atomic_path",
    "atomic_write_text",
    "atomic_write_json",
    "save_checkpoint",
    "load_checkpoint",
    "rng_state",
    "set_rng_state",
]


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """``torch.save`` ``state`` atomically (tensors and plain Python data only)."""
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint` without executing code.

    Raises:
        FileNotFoundError: there is no file at ``path``.
        CorruptFileError: ``corrupt checkpoint: <path>: ...`` for an empty, truncated or
            foreign file (or one that holds something other than a mapping).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}; start the run without --resume")
    if path.stat().st_size == 0:
        raise CorruptFileError(f"corrupt checkpoint: {path}: the file is empty; start the run again in a new --out")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, a foreign pickle, a tensor of an unknown class ...
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CorruptFileError(f"corrupt checkpoint: {path}: {type(exc).__name__}: {msg[:300]}; start the run "
                               f"again in a new --out") from None
    if not isinstance(state, dict):
        raise CorruptFileError(f"corrupt checkpoint: {path}: it holds a {type(state).__name__}, not a runner "
                               f"checkpoint; start the run again in a new --out")
    return state


def rng_state() -> dict[str, Any]:
    """The states of torch's, NumPy's and Python's global generators, as checkpointable data."""
    py = random.getstate()
    np_state = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        # Python's state is (version, tuple of 625 ints, gauss_next)
        "python": [py[0], torch.tensor(py[1], dtype=torch.int64), py[2]],
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), int(np_state[2]),
                  int(np_state[3]), float(np_state[4])],
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore the generators saved by :func:`rng_state`."""
    torch.set_rng_state(state["torch"])
    v, internal, gauss = state["python"]
    random.setstate((int(v), tuple(int(i) for i in internal.tolist()), gauss))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), int(pos), int(has_gauss), float(cached)))
