"""Check that a configuration can be built, before any data is generated or file written.

:func:`~robustgame.configuration.loader.config_from_dict` checks names, types and ranges; this builds
every component once, as the runner will, but on stand-in data (the dataset's ``info`` with a
zero-mean, unit-std normaliser and one row of ``x0``), so a bad component argument
(``hidden_size: abc``, a NaN bound, ``u_min > u_max``), a device this machine lacks, or split
sizes that cannot fit in memory are a :class:`~robustgame.errors.ConfigError` naming the
section, in well under a second::

    cfg = load_config("configs/arima.yaml", overrides)
    preflight(cfg)          # then write config.yaml and start
"""

from __future__ import annotations

import os
from types import SimpleNamespace
from typing import Any

import torch
from tensordict import TensorDict

from robustgame.errors import ConfigError
from robustgame.registry import make
from robustgame.runner import build
from robustgame.runner.checkpoint import rng_state, set_rng_state
from robustgame.configuration.loader import ExperimentConfig

__all__ = ["preflight", "check_device", "check_memory"]


def check_device(device: str) -> None:
    """A device of a kind this machine has (``cuda:1`` needs two GPUs).

    Raises:
        ConfigError: saying which devices there are.
    """
    d = torch.device(device)
    if d.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0 or (d.index is not None and d.index >= n):
            raise ConfigError(f"device {device!r}: this machine has {n} CUDA device(s); use 'cpu'"
                              + (f" or cuda:0..cuda:{n - 1}" if n else ""))
    elif d.type == "mps" and not (hasattr(torch.backends, "mps") and torch.backends.mps.is_available()):
        raise ConfigError(f"device {device!r}: MPS is not available on this machine; use 'cpu'")


def _physical_memory() -> int | None:
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # not POSIX
        return None


def check_memory(ds: Any, info: Any, dtype: str, limit: int | None = None) -> None:
    """Refuse split sizes whose arrays alone exceed this machine's memory (``limit`` bytes;
    default: physical memory), for datasets that declare ``sizes`` (split -> rows)."""
    sizes = getattr(ds, "sizes", None)
    limit = _physical_memory() if limit is None else limit
    if not isinstance(sizes, dict) or not limit:
        return
    rows = sum(int(v) for v in sizes.values())
    per_row = info.history_len * info.in_channels + info.horizon * info.out_channels + info.state_dim
    need = rows * per_row * (8 if dtype == "float64" else 4)
    if need > limit:
        big = max(sizes, key=lambda k: int(sizes[k]))
        raise ConfigError(f"dataset {getattr(ds, 'name', '')!r}: its splits ({', '.join(f'{k} {v}' for k, v in sizes.items())} "
                          f"rows) need about {need / 2**30:.3g} GiB for their arrays alone, more than this machine's "
                          f"{limit / 2**30:.3g} GiB; make n_{big} and the other sizes smaller, or the history and horizon "
                          f"({info.history_len} and {info.horizon} steps) shorter")


def _stand_in(info: Any) -> build.ExperimentData:
    """Data shaped like the dataset's, without generating it."""
    p, q = int(info.in_channels), int(info.out_channels)
    norm = SimpleNamespace(history_mean=[0.0] * p, history_std=[1.0] * p, future_mean=[0.0] * q, future_std=[1.0] * q)
    x0 = TensorDict({"x0": torch.zeros(1, int(info.state_dim))}, batch_size=[1])
    return build.ExperimentData({"train": x0}, info, norm)


def _built(section: str, name: str, fn, *args):
    try:
        return fn(*args)
    except ConfigError as exc:
        raise ConfigError(f"{section} ({name!r}): {exc}") from None
    except Exception as exc:  # a component's own check (or a raw TypeError) of a configured argument
        raise ConfigError(f"{section} ({name!r}): cannot be built with the configured arguments: "
                          f"{type(exc).__name__}: {exc}") from None


def preflight(cfg: ExperimentConfig) -> None:
    """Build every component of ``cfg`` once on stand-in data (module docstring); the global
    random generators are left as they were.

    Raises:
        ConfigError: the first component that cannot be built, a missing device, or split
            sizes beyond this machine's memory.
    """
    check_device(cfg.device)
    saved = rng_state()
    try:
        args = dict(cfg.dataset.args)
        args.setdefault("seed", cfg.seed)
        ds = _built("dataset", cfg.dataset.name, lambda: make("dataset", cfg.dataset.name, dtype=cfg.dtype, **args))
        info = _built("dataset", cfg.dataset.name, lambda: ds.info)
        check_memory(ds, info, cfg.dtype)
        data = _stand_in(info)
        f = _built("forecaster", cfg.forecaster.name, build.build_forecaster, cfg, data)
        a = _built("adversary", cfg.adversary.name, build.build_adversary, cfg, data)
        ctrl = _built("controller", cfg.controller.name, build.build_controller, cfg, data)
        _built("solver", cfg.solver.name, build.build_solver, cfg, f, a)
        _built("game", "GameCost", build.build_game_cost, cfg, data, f, a, ctrl)
        from robustgame.runner.phases.evaluate import build_conditions
        from robustgame.runner.schemes import build_schemes

        exp = build.Experiment(cfg, data, ctrl, build.adversary_channels(cfg, data))
        for obj in [*build_schemes(cfg), *build_conditions(cfg).values()]:
            _built(obj.section or obj.name, obj.name, obj.preflight, exp)
    finally:
        set_rng_state(saved)
