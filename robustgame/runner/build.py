"""Build an experiment's components from its configuration, through the registry only.

The runner fills in what it can derive (:data:`~robustgame.runner.config.DERIVED_ARGS`): the
forecaster's and adversary's sizes and normalisation from the dataset, the adversary's
channel mask from the dataset (unless the configuration sets one), the controller's horizon,
and the solver's two parameter sets. Model initialisation is seeded per model, so a resumed
run rebuilds exactly the modules it had before loading their saved parameters.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict

from robustgame.costs import GameCost
from robustgame.errors import ConfigError, ShapeError
from robustgame.registry import make, spec
from robustgame.runner.config import ExperimentConfig

__all__ = ["ExperimentData", "load_data", "build_forecaster", "build_adversary", "build_controller",
           "build_solver", "build_game_cost", "seed_for", "DTYPES"]

DTYPES = {"float32": torch.float32, "float64": torch.float64}


def seed_for(base: int, label: str) -> int:
    """A seed for one phase or model, fixed by the run's seed and a label (stable across
    processes, unlike ``hash``), so each phase's randomness is independent of what ran before it."""
    h = 0
    for ch in label:
        h = (h * 131 + ord(ch)) % 1_000_003
    return (int(base) * 1_000_003 + h) % (2**63 - 1)


@dataclass
class ExperimentData:
    """The dataset's splits, its description, normaliser and the optional real-series test set.

    Attributes:
        splits: split name -> TensorDict ``[N]`` with ``history`` ``[N, H, p]``, ``future``
            ``[N, F, q]``, ``x0`` ``[N, n]``, on the run's device and dtype.
        info: the dataset's ``info`` dataclass (history_len, in_channels, horizon, ...).
        normalizer: the dataset's normaliser (per-channel means and stds fit on train).
        real: the real-series test set, or ``None``.
    """

    splits: dict[str, TensorDict]
    info: Any
    normalizer: Any
    real: TensorDict | None = None

    def stat(self, name: str) -> torch.Tensor:
        """A normaliser statistic (``history_mean``, ``future_std``, ...) as a float64 tensor."""
        return torch.as_tensor(getattr(self.normalizer, name), dtype=torch.float64).reshape(-1).clone()


def _accepts(kind: str, name: str, arg: str) -> bool:
    params = spec(kind, name).parameters()
    return params is None or arg in params


def _to_run(td: TensorDict, dtype: torch.dtype, device: str) -> TensorDict:
    td = td.to(device)
    return td.apply(lambda t: t.to(dtype) if t.is_floating_point() else t)


def _check_split(td: TensorDict, name: str, info: Any) -> None:
    H, p, F, q = info.history_len, info.in_channels, info.horizon, info.out_channels
    for key, shape in (("history", (H, p)), ("future", (F, q))):
        if key not in td.keys():
            raise ShapeError(f"dataset split {name!r} has no {key!r} entry (keys: {list(td.keys())})")
        if tuple(td.get(key).shape[1:]) != shape:
            raise ShapeError(f"dataset split {name!r}: {key} is {list(td.get(key).shape)}, the dataset's info "
                             f"says [N, {shape[0]}, {shape[1]}]")
    if "x0" not in td.keys():
        raise ShapeError(f"dataset split {name!r} has no 'x0' entry (keys: {list(td.keys())})")


def load_data(cfg: ExperimentConfig, need: tuple[str, ...]) -> ExperimentData:
    """Make the dataset (and the real-series set) and load the splits in ``need``."""
    dtype, device = DTYPES[cfg.dtype], cfg.device
    args = dict(cfg.dataset.args)
    args.setdefault("seed", cfg.seed)
    ds = make("dataset", cfg.dataset.name, dtype=cfg.dtype, **args)
    missing = [s for s in need if s not in ds.split_names]
    if missing:
        raise ConfigError(f"dataset {cfg.dataset.name!r} has no split(s) {missing}; it has {list(ds.split_names)}")
    splits = {}
    for name in need:
        td = ds.split(name)
        _check_split(td, name, ds.info)
        splits[name] = _to_run(td, dtype, device)
    real = None
    if "real" in cfg.conditions and cfg.real is None:
        if "real" not in ds.split_names:
            raise ConfigError(f"evaluation.conditions has 'real' but dataset {cfg.dataset.name!r} has no 'real' split "
                              f"(splits: {list(ds.split_names)}); remove the condition or add a 'real' section "
                              f"naming a dataset of real series")
        td = ds.split("real")
        _check_split(td, "real", ds.info)
        real = _to_run(td, dtype, device)
    elif cfg.real is not None:
        rargs = dict(cfg.real.args)
        for k, v in (("history_len", ds.info.history_len), ("horizon", ds.info.horizon)):
            if _accepts("dataset", cfg.real.name, k):
                rargs[k] = v
        rargs.setdefault("seed", cfg.seed)
        rds = make("dataset", cfg.real.name, dtype=cfg.dtype, **rargs)
        names = list(rds.split_names)
        split = "test" if "test" in names else names[0]
        td = rds.split(split)
        _check_split(td, f"{cfg.real.name}:{split}", ds.info)
        real = _to_run(td, dtype, device)
    return ExperimentData(splits, ds.info, ds.normalizer, real)


def build_forecaster(cfg: ExperimentConfig, data: ExperimentData) -> torch.nn.Module:
    """The configured forecaster, initialised with a seed of its own."""
    info = data.info
    torch.manual_seed(seed_for(cfg.seed, "forecaster-init"))
    f = make(
        "forecaster", cfg.forecaster.name,
        history_len=info.history_len, in_channels=info.in_channels, horizon=info.horizon,
        out_channels=info.out_channels, history_mean=data.stat("history_mean"), history_std=data.stat("history_std"),
        future_mean=data.stat("future_mean"), future_std=data.stat("future_std"), **cfg.forecaster.args,
    )
    return f.to(device=cfg.device, dtype=DTYPES[cfg.dtype])


def adversary_channels(cfg: ExperimentConfig, data: ExperimentData) -> list[int] | None:
    """The channels the adversary may perturb: the configuration's, else the dataset's."""
    if "channel_mask" in cfg.adversary.args:
        return cfg.adversary.args["channel_mask"]
    chans = getattr(data.info, "adversary_channels", None)
    return None if chans is None else list(chans)


def build_adversary(cfg: ExperimentConfig, data: ExperimentData) -> torch.nn.Module:
    """The configured adversary (near-zero perturbation at initialisation, by contract)."""
    info = data.info
    args = dict(cfg.adversary.args)
    args["channel_mask"] = adversary_channels(cfg, data)
    torch.manual_seed(seed_for(cfg.seed, "adversary-init"))
    a = make(
        "adversary", cfg.adversary.name,
        history_len=info.history_len, in_channels=info.in_channels,
        history_mean=data.stat("history_mean"), history_std=data.stat("history_std"), **args,
    )
    return a.to(device=cfg.device, dtype=DTYPES[cfg.dtype])


def build_controller(cfg: ExperimentConfig, data: ExperimentData):
    """The configured controller for the dataset's horizon."""
    ctrl = make("controller", cfg.controller.name, horizon=int(data.info.horizon), **cfg.controller.args)
    p = ctrl.problem
    if p.q != data.info.out_channels:
        raise ConfigError(
            f"the controller tracks q = {p.q} channels (rows of C, or n = {p.n} without C), but the dataset's future "
            f"has {data.info.out_channels}; fix controller.C or the matrices"
        )
    n = data.splits[next(iter(data.splits))].get("x0").shape[-1]
    if p.n != n:
        raise ConfigError(f"the controller's state has n = {p.n} entries (rows of A) but the dataset's x0 has {n}")
    if isinstance(ctrl, torch.nn.Module):
        ctrl = ctrl.to(cfg.device)
    return ctrl


def build_solver(cfg: ExperimentConfig, forecaster: torch.nn.Module, adversary: torch.nn.Module):
    """The configured game solver over the forecaster's (min) and adversary's (max) parameters."""
    return make("solver", cfg.solver.name, min_params=[p for p in forecaster.parameters()],
                max_params=[p for p in adversary.parameters()], **cfg.solver.args)


def build_game_cost(cfg: ExperimentConfig, data: ExperimentData, forecaster, adversary, controller) -> GameCost:
    """𝒥 with the configured λf, λa and (by default) the training data's stds as scales."""
    scale = cfg.game.scale_by_std
    return GameCost(
        forecaster, adversary, controller, cfg.game.lambda_f, cfg.game.lambda_a,
        history_scale=data.stat("history_std") if scale else None,
        future_scale=data.stat("future_std") if scale else None,
    )


def signature_accepts(fn, name: str) -> bool:
    """Whether callable ``fn`` takes a keyword ``name`` (or ``**kwargs``)."""
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return True
    return any(p.kind is p.VAR_KEYWORD or p.name == name for p in params)
