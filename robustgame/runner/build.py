"""Build an experiment once, from its configuration, through the registry only.

:class:`Experiment` is the bundle every phase works with: the data, the controller, factories
for forecasters and adversaries (fresh, or from saved state), the game cost, and the extra data
sets (validation, oracle, extra test sets) that :class:`~robustgame.configuration.loader.DataRef`
names. The arguments the runner derives for each component (sizes, normalisation, parameters)
are declared once in :data:`~robustgame.configuration.derived.DERIVED_ARGS`. Model initialisation is
seeded per model, so a resumed run rebuilds exactly the modules it had before loading their
saved parameters.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDict

from robustgame.costs import GameCost
from robustgame.datasets.base import resolve_dtype
from robustgame.errors import ConfigError, ShapeError
from robustgame.registry import check_config_keys, make, spec
from robustgame.seeding import seed_for
from robustgame.configuration.loader import DataRef, ExperimentConfig
from robustgame.configuration.derived import inject

__all__ = ["Experiment", "ExperimentData", "load_data", "load_data_ref", "build_forecaster", "build_adversary",
           "build_controller", "build_solver", "build_game_cost", "adversary_channels"]





@dataclass
class ExperimentData:
    """The dataset's splits, its description, normaliser and the optional real-series test set.

    Attributes:
        splits: split name -> TensorDict ``[N]`` with ``history`` ``[N, H, p]``, ``future``
            ``[N, F, q]``, ``x0`` ``[N, n]``, on the run's device and dtype.
        info: the dataset's ``info`` dataclass (history_len, in_channels, horizon, ...).
        normalizer: the dataset's normaliser (per-channel means and stds fit on train).
        real: the real-series test set, or ``None``.
        dataset: the dataset object itself.
    """

    splits: dict[str, TensorDict]
    info: Any
    normalizer: Any
    real: TensorDict | None = None
    dataset: Any = None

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


def _make_dataset(cfg: ExperimentConfig, overrides: dict[str, Any] | None = None):
    args = dict(cfg.dataset.args)
    args.update(overrides or {})
    args.setdefault("seed", cfg.seed)
    return make("dataset", cfg.dataset.name, **inject("dataset", {"dtype": cfg.dtype}, args))


def load_data(cfg: ExperimentConfig, need: tuple[str, ...]) -> ExperimentData:
    """Make the dataset (and the real-series set) and load the splits in ``need``."""
    dtype, device = resolve_dtype(cfg.dtype), cfg.device
    ds = _make_dataset(cfg)
    missing = [s for s in need if s not in ds.split_names]
    if missing:
        raise ConfigError(f"dataset {cfg.dataset.name!r} has no split(s) {missing}; it has {list(ds.split_names)}")
    splits = {}
    for name in need:
        td = ds.split(name)
        _check_split(td, name, ds.info)
        splits[name] = _to_run(td, dtype, device)
    real = None
    if cfg.real is not None:  # a dataset of its own for the condition that reads the `real` section
        rargs = dict(cfg.real.args)
        derived = {"dtype": cfg.dtype}
        for k, v in (("history_len", ds.info.history_len), ("horizon", ds.info.horizon)):
            if _accepts("dataset", cfg.real.name, k):
                derived[k] = v
        rargs.setdefault("seed", cfg.seed)
        rds = make("dataset", cfg.real.name, **inject("real", derived, rargs))
        names = list(rds.split_names)
        split = "test" if "test" in names else names[0]
        td = rds.split(split)
        _check_split(td, f"{cfg.real.name}:{split}", ds.info)
        real = _to_run(td, dtype, device)
    return ExperimentData(splits, ds.info, ds.normalizer, real, ds)


def data_refs(cfg: ExperimentConfig) -> dict[str, DataRef]:
    """Every :class:`DataRef` a configuration uses, by the configuration key that sets it: the
    extra test sets, the validation set, and those the run's schemes and conditions read."""
    from robustgame.runner.phases.evaluate import build_conditions
    from robustgame.runner.schemes import build_schemes

    refs = {f"evaluation.extra.{k}": v for k, v in cfg.evaluation.extra.items()}
    if cfg.selection.data is not None:
        refs["selection.data"] = cfg.selection.data
    for obj in [*build_schemes(cfg), *build_conditions(cfg).values()]:
        refs.update(obj.data_refs())
    return refs


def check_data_refs(cfg: ExperimentConfig) -> None:
    """Refuse, before any work, a :class:`DataRef` whose dataset arguments the dataset does not take.

    Raises:
        ConfigError: naming the configuration key and suggesting the right argument.
    """
    for where, ref in data_refs(cfg).items():
        _check_ref_args(cfg, ref, where)


def _check_ref_args(cfg: ExperimentConfig, ref: DataRef, where: str) -> None:
    """A :class:`DataRef`'s dataset overrides must be arguments of the dataset (``dtype`` is the run's)."""
    accepted = spec("dataset", cfg.dataset.name).parameters()
    if accepted is not None:
        check_config_keys(ref.dataset, [a for a in accepted if a != "dtype"],
                          f"{where}.dataset (arguments of dataset {cfg.dataset.name!r})")


def load_data_ref(cfg: ExperimentConfig, ref: DataRef, where: str, main: ExperimentData) -> TensorDict:
    """The split ``ref`` names (a split of the run's dataset, made with ``ref.dataset``'s argument
    overrides), checked against the main dataset's sizes, on the run's device and dtype.

    Raises:
        ConfigError: an unknown split or dataset argument (``where`` names the configuration key).
    """
    if ref.dataset:
        _check_ref_args(cfg, ref, where)
        ds = _make_dataset(cfg, ref.dataset)
    else:
        ds = main.dataset if main.dataset is not None else _make_dataset(cfg)
    if ref.split not in ds.split_names:
        import difflib

        close = difflib.get_close_matches(ref.split, list(ds.split_names), n=1)
        raise ConfigError(f"{where}.split: dataset {cfg.dataset.name!r} has no split {ref.split!r}"
                          + (f" (did you mean {close[0]!r}?)" if close else "") + f"; splits: {list(ds.split_names)}")
    td = ds.split(ref.split)
    _check_split(td, f"{where} ({ref.split})", main.info)
    return _to_run(td, resolve_dtype(cfg.dtype), cfg.device)


def _forecaster_derived(data: ExperimentData, name: str) -> dict[str, Any]:
    info = data.info
    derived = dict(history_len=info.history_len, in_channels=info.in_channels, horizon=info.horizon,
                   out_channels=info.out_channels, history_mean=data.stat("history_mean"),
                   history_std=data.stat("history_std"), future_mean=data.stat("future_mean"),
                   future_std=data.stat("future_std"))
    # forecasters with a physical prior need dt and the channel names; only those that name the
    # argument get it (a plugin taking **kwargs would pass it on to a network that does not)
    try:
        named = inspect.signature(spec("forecaster", name).factory).parameters
    except (TypeError, ValueError):
        named = {}
    if "dataset_info" in named:
        derived["dataset_info"] = info
    return derived


def build_forecaster(cfg: ExperimentConfig, data: ExperimentData) -> torch.nn.Module:
    """The configured forecaster, initialised with a seed of its own."""
    torch.manual_seed(seed_for(cfg.seed, "forecaster-init"))
    args = inject("forecaster", _forecaster_derived(data, cfg.forecaster.name), cfg.forecaster.args)
    f = make("forecaster", cfg.forecaster.name, **args)
    return f.to(device=cfg.device, dtype=resolve_dtype(cfg.dtype))


def forecaster_spec(cfg: ExperimentConfig, data: ExperimentData) -> dict[str, Any]:
    """The registered name and every constructor argument of the configured forecaster, as
    plain data (tensors as lists): what a self-describing forecaster file stores beside its
    weights (see :mod:`robustgame.analysis.load`)."""
    args = inject("forecaster", _forecaster_derived(data, cfg.forecaster.name), cfg.forecaster.args)
    plain = {}
    for k, v in args.items():
        if isinstance(v, torch.Tensor):
            v = v.tolist()
        elif hasattr(v, "to_dict"):
            v = {"__dataset_info__": v.to_dict()}
        plain[k] = v
    return {"kind": "forecaster", "name": cfg.forecaster.name, "args": plain, "dtype": cfg.dtype}


def adversary_channels(cfg: ExperimentConfig, data: ExperimentData) -> list[int] | None:
    """The channels the adversary may perturb: the configuration's, else the dataset's."""
    if "channel_mask" in cfg.adversary.args:
        return cfg.adversary.args["channel_mask"]
    chans = getattr(data.info, "adversary_channels", None)
    return None if chans is None else list(chans)


def _adversary_args(cfg: ExperimentConfig, data: ExperimentData, args: dict[str, Any]) -> dict[str, Any]:
    info = data.info
    args = dict(args)
    args["channel_mask"] = adversary_channels(cfg, data)
    derived = dict(history_len=info.history_len, in_channels=info.in_channels,
                   history_mean=data.stat("history_mean"), history_std=data.stat("history_std"))
    return inject("adversary", derived, args)


def build_adversary(cfg: ExperimentConfig, data: ExperimentData) -> torch.nn.Module:
    """The configured adversary (near-zero perturbation at initialisation, by contract)."""
    torch.manual_seed(seed_for(cfg.seed, "adversary-init"))
    a = make("adversary", cfg.adversary.name, **_adversary_args(cfg, data, cfg.adversary.args))
    return a.to(device=cfg.device, dtype=resolve_dtype(cfg.dtype))


def build_inner_max(cfg: ExperimentConfig, data: ExperimentData, *, steps: int, restarts: int, norm: str,
                    step_size: float | None, seed: int, bound: float | list[float] | None = None):
    """A per-sample PGD maximiser on the adversary's channels, in the run's threat model (its
    box ``adversary.bound``) unless ``bound`` names another box: for the ``robust_pgd`` scheme
    (``pgd.bound``), the ``attack`` condition and validation."""
    if bound is None:
        bound = cfg.adversary.args.get("bound")
    args = {"bound": bound, "steps": steps, "restarts": restarts, "norm": norm, "step_size": step_size,
            "seed": seed}
    a = make("adversary", "pgd", **_adversary_args(cfg, data, args))
    return a.to(device=cfg.device, dtype=resolve_dtype(cfg.dtype))


def build_per_sample_adversary(cfg: ExperimentConfig, data: ExperimentData, name: str,
                               bound: float | list[float] | None = None, history_len: int | None = None,
                               **args: Any):
    """The registered per-sample adversary ``name`` (e.g. a gradient-free search) on the
    adversary's channels, in the run's threat model (its box ``adversary.bound``) unless
    ``bound`` names another box; ``args`` are its own (``queries``, ``seed``, ...).
    ``history_len``: the length of what it perturbs, where that is not one history (e.g. the K
    windows of a closed-loop episode, stacked)."""
    if bound is None:
        bound = cfg.adversary.args.get("bound")
    built = _adversary_args(cfg, data, {"bound": bound, **args})
    if history_len is not None:
        built["history_len"] = int(history_len)
    a = make("adversary", name, **built)
    if getattr(a, "per_sample", False) is not True:
        raise ConfigError(f"adversary {name!r} is not a per-sample adversary (it has no per_sample = True)")
    return a.to(device=cfg.device, dtype=resolve_dtype(cfg.dtype))


def build_controller(cfg: ExperimentConfig, data: ExperimentData):
    """The configured controller for the dataset's horizon."""
    args = inject("controller", {"horizon": int(data.info.horizon)}, cfg.controller.args)
    ctrl = make("controller", cfg.controller.name, **args)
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
    derived = {"min_params": list(forecaster.parameters()), "max_params": list(adversary.parameters())}
    return make("solver", cfg.solver.name, **inject("solver", derived, cfg.solver.args))


def build_game_cost(cfg: ExperimentConfig, data: ExperimentData, forecaster, adversary, controller) -> GameCost:
    """𝒥 with the configured λf, λa and (by default) the training data's stds as scales."""
    scale = cfg.game.scale_by_std
    return GameCost(
        forecaster, adversary, controller, cfg.game.lambda_f, cfg.game.lambda_a,
        history_scale=data.stat("history_std") if scale else None,
        future_scale=data.stat("future_std") if scale else None,
    )


@dataclass
class Experiment:
    """An experiment built once: what every phase needs.

    Attributes:
        cfg: the validated configuration.
        data: the main dataset's splits (:class:`ExperimentData`).
        controller: the configured controller.
        channels: the adversary's channels (``None``: all).
    """

    cfg: ExperimentConfig
    data: ExperimentData
    controller: Any
    channels: list[int] | None = None
    _refs: dict[str, TensorDict] = field(default_factory=dict, repr=False)

    @classmethod
    def build(cls, cfg: ExperimentConfig, need: tuple[str, ...] | None = None) -> "Experiment":
        """Load the data the configuration needs and build the controller."""
        if need is None:
            need = needed_splits(cfg)
        data = load_data(cfg, need)
        controller = build_controller(cfg, data)
        return cls(cfg, data, controller, adversary_channels(cfg, data))

    # -- models ---------------------------------------------------------------------------
    def forecaster(self, state: dict | None = None, *, eval_mode: bool = False) -> torch.nn.Module:
        """A forecaster as configured (fresh, or with ``state`` loaded)."""
        return _restored(build_forecaster(self.cfg, self.data), state, eval_mode)

    def adversary(self, state: dict | None = None, *, eval_mode: bool = False) -> torch.nn.Module:
        """The configured network adversary (fresh, or with ``state`` loaded)."""
        return _restored(build_adversary(self.cfg, self.data), state, eval_mode)

    def inner_max(self, *, steps: int, restarts: int = 1, norm: str = "sign", step_size: float | None = None,
                  seed: int = 0, bound: float | list[float] | None = None):
        """A per-sample PGD maximiser under the run's threat model (or in the box ``bound``)."""
        return build_inner_max(self.cfg, self.data, steps=steps, restarts=restarts, norm=norm,
                               step_size=step_size, seed=seed, bound=bound)

    def per_sample_adversary(self, name: str, *, bound: float | list[float] | None = None,
                             history_len: int | None = None, **args: Any):
        """The registered per-sample adversary ``name`` under the run's threat model (or in ``bound``)."""
        return build_per_sample_adversary(self.cfg, self.data, name, bound, history_len, **args)

    def game_cost(self, forecaster, adversary=None) -> GameCost:
        """𝒥 for ``forecaster`` against ``adversary`` (``None``: clean histories)."""
        return build_game_cost(self.cfg, self.data, forecaster, adversary, self.controller)

    def solver(self, forecaster: torch.nn.Module, adversary: torch.nn.Module):
        """The configured game solver over the two players' parameters."""
        return build_solver(self.cfg, forecaster, adversary)

    def cost_kwargs(self) -> dict[str, Any]:
        """The reported per-sample cost's settings (λ's, scales), the same for every condition."""
        cfg = self.cfg
        scale = cfg.game.scale_by_std
        return dict(lambda_f=cfg.game.lambda_f, lambda_a=cfg.game.lambda_a,
                    history_scale=self.stat("history_std") if scale else None,
                    future_scale=self.stat("future_std") if scale else None,
                    include_perturbation_penalty=cfg.evaluation.include_perturbation_penalty,
                    batch_size=cfg.evaluation.batch_size)

    def stat(self, name: str) -> torch.Tensor:
        return self.data.stat(name)

    # -- data ------------------------------------------------------------------------------
    def data_ref(self, ref: DataRef, where: str) -> TensorDict:
        """The data set a :class:`DataRef` names (built once per run and key)."""
        key = f"{where}:{ref.split}:{sorted(ref.dataset.items())!r}"
        if key not in self._refs:
            self._refs[key] = load_data_ref(self.cfg, ref, where, self.data)
        return self._refs[key]


def _restored(module: torch.nn.Module, state: dict | None, eval_mode: bool) -> torch.nn.Module:
    if state is not None:
        module.load_state_dict(state)
    return module.eval() if eval_mode else module


def needed_splits(cfg: ExperimentConfig) -> tuple[str, ...]:
    """The main dataset's splits a run uses: ``train``, and those its schemes and conditions
    declare (e.g. Data Added's fresh draws, ``extra``; the OoD condition's ``ood``)."""
    from robustgame.registry import spec
    from robustgame.runner.schemes import scheme_class

    need = ["train", "test"]
    for s in cfg.schemes.run:
        need += [split for split in scheme_class(s).splits if split not in need]
    for c in cfg.evaluation.conditions:
        need += [split for split in spec("condition", c).factory.needed_splits(cfg) if split not in need]
    return tuple(need)
