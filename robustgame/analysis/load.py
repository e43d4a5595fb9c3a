"""Use a finished run: its configuration, results and trained models, without retyping sizes.

::

    run = robustgame.load_run("runs/arima")
    f = run.forecaster("robust_pgd")                 # eval mode, the run's weights
    test = run.dataset().split("test")
    game = run.game_cost("robust_pgd")               # the run's λ's and scales, no adversary
    game(test)["loss_game"]                          # = results.json's original-test mean

    f = robustgame.load_forecaster("runs/arima/models/robust_pgd.pt")   # no configuration needed

Nothing here executes code from the folder: the configuration is read with a safe YAML loader
and every model file with ``torch.load(weights_only=True)``; components are made by registered
name only.
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path
from typing import Any

import torch

from robustgame.errors import ConfigError, CorruptFileError, UnknownComponentError

__all__ = ["Run", "load_run", "load_results", "load_forecaster", "export_forecaster"]


def load_results(out_dir: str | Path) -> dict[str, Any]:
    """Read ``results.json`` of a finished run (named errors: see
    :meth:`~robustgame.runner.rundir.RunDir.read_results`)."""
    from robustgame.runner.rundir import RunDir

    return RunDir(out_dir).read_results()


class Run:
    """A finished (or checkpointed) run folder, read back.

    Attributes:
        path: the folder.
        config: the :class:`~robustgame.configuration.loader.ExperimentConfig` it ran.
    """

    def __init__(self, path: str | Path) -> None:
        from robustgame.configuration.loader import config_from_dict
        from robustgame.runner.rundir import RunDir

        self.rundir = RunDir(path)
        self.path = self.rundir.path
        if not self.rundir.config_path.is_file():
            raise ConfigError(f"{self.path} holds no run (no config.yaml): pass the --out folder of a run")
        self.config = config_from_dict(self.rundir.read_config())

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r}, schemes={self.config.schemes.run})"

    @cached_property
    def results(self) -> dict[str, Any]:
        """``results.json`` (raises FileNotFoundError for an unfinished run)."""
        return self.rundir.read_results()

    @cached_property
    def _state(self) -> dict[str, Any]:
        return self.rundir.load_checkpoint()

    @cached_property
    def experiment(self):
        """The :class:`~robustgame.runner.build.Experiment` rebuilt from the configuration
        (data regenerated from its seed, or read from the dataset cache)."""
        from robustgame.runner.build import Experiment

        return Experiment.build(self.config)

    def _models(self) -> dict[str, Any]:
        models = self._state.get("models")
        if not isinstance(models, dict):
            raise CorruptFileError(f"corrupt checkpoint: {self.rundir.checkpoint_path}: it holds no models")
        return models

    def forecaster(self, scheme: str) -> torch.nn.Module:
        """The trained forecaster of ``scheme`` (``"pretrained"`` too), in eval mode."""
        models = self._models()
        if scheme not in models or not isinstance(models[scheme], dict):
            trained = sorted(k for k, v in models.items() if isinstance(v, dict))
            raise UnknownComponentError(f"run {self.path} has no forecaster {scheme!r}; it has {trained}")
        return self.experiment.forecaster(models[scheme], eval_mode=True)

    def adversary(self, scheme: str | None = None) -> torch.nn.Module:
        """The final network adversary a game scheme left for others (the paper game's θa*, which
        the ``adversarial`` condition applies), in eval mode. ``scheme`` defaults to the first
        scheme of ``schemes.run`` that left one."""
        left = self._state.get("left")
        if not isinstance(left, dict):
            raise CorruptFileError(f"corrupt checkpoint: {self.rundir.checkpoint_path}: it holds no 'left'")
        have = [s for s in self.config.schemes.run if isinstance(left.get(s), dict) and "adversary" in left[s]]
        if scheme is None and have:
            scheme = have[0]
        if scheme is None or scheme not in have:
            which = "" if scheme is None else f" from {scheme!r}"
            raise UnknownComponentError(f"run {self.path} trained no network adversary{which} (schemes: "
                                        f"{self.config.schemes.run}; schemes that left one: {have})")
        return self.experiment.adversary(left[scheme]["adversary"], eval_mode=True)

    def histories(self, condition: str, scheme: str) -> torch.Tensor:
        """The perturbed test histories ``[N, H, p]`` that ``scheme`` was scored on under an
        attacked ``condition`` (``adversarial``: the robust game's final adversary; ``attack``:
        the fresh attack on this scheme's forecaster)."""
        saved = self._state.get("attacked_histories") or {}
        if condition not in saved.get(scheme, {}):
            have = sorted({c for s in saved.values() for c in s})
            raise UnknownComponentError(f"run {self.path} saved no perturbed histories of {scheme!r} under "
                                        f"{condition!r}; attacked conditions: {have}")
        return saved[scheme][condition]

    def controller(self):
        """The run's controller."""
        return self.experiment.controller

    def dataset(self):
        """The configured dataset object (``.split("test")``, ``.info``, ``.normalizer``)."""
        return self.experiment.data.dataset

    def game_cost(self, scheme: str, adversary=None):
        """𝒥 for ``scheme``'s forecaster with the run's λ's and scales; no adversary unless
        given, so on a clean test set its mean total equals the reported mean."""
        return self.experiment.game_cost(self.forecaster(scheme), adversary)


def load_run(path: str | Path) -> Run:
    """Read the run in folder ``path`` (see :class:`Run`)."""
    return Run(path)


def load_forecaster(path: str | Path, map_location: str | torch.device = "cpu") -> torch.nn.Module:
    """A forecaster from a self-describing file (``models/<scheme>.pt`` of a run, or one written
    by ``robustgame export``), in eval mode: made by its registered name and saved arguments,
    with its weights; read with ``weights_only=True``.

    Raises:
        CorruptFileError: the file is not such a forecaster file.
    """
    from robustgame.registry import make
    from robustgame.runner.phases.outputs import FORECASTER_FORMAT

    p = Path(path)
    try:
        obj = torch.load(p, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:
        raise CorruptFileError(f"corrupt forecaster file: {p}: {type(exc).__name__}: {exc}") from None
    if not isinstance(obj, dict) or obj.get("format") != FORECASTER_FORMAT:
        raise CorruptFileError(f"{p} is not a robustgame forecaster file (format {FORECASTER_FORMAT!r}); export one "
                               f"with `robustgame export RUN --scheme NAME -o FILE`")
    missing = [k for k in ("name", "args", "state_dict") if k not in obj]
    if missing or not isinstance(obj.get("args"), dict) or not isinstance(obj.get("state_dict"), dict):
        raise CorruptFileError(f"corrupt forecaster file: {p}: it lacks {missing or 'a mapping of args and weights'}; "
                               f"export it again from its run")
    if obj.get("dtype", "float32") not in ("float32", "float64"):
        raise CorruptFileError(f"corrupt forecaster file: {p}: dtype {obj.get('dtype')!r}; robustgame's forecasters "
                               f"are float32 or float64")
    args = {}
    for k, v in obj["args"].items():
        if isinstance(v, dict) and "__dataset_info__" in v:
            from robustgame.datasets.base import DatasetInfo

            v = DatasetInfo(**v["__dataset_info__"])
        elif k in ("history_mean", "history_std", "future_mean", "future_std"):
            v = torch.as_tensor(v, dtype=torch.float64)
        args[k] = v
    from robustgame.datasets.base import resolve_dtype

    try:
        f = make("forecaster", obj["name"], **args).to(dtype=resolve_dtype(obj.get("dtype", "float32")))
        f.load_state_dict(obj["state_dict"])
    except (UnknownComponentError, ConfigError):
        raise
    except Exception as exc:  # arguments that do not build it, or weights of another shape
        raise CorruptFileError(f"corrupt forecaster file: {p}: its arguments and weights do not make forecaster "
                               f"{obj['name']!r}: {type(exc).__name__}: {str(exc)[:300]}") from None
    return f.eval()


def headline_scheme(run_dir: str | Path) -> str:
    """The run's first robust scheme in ``schemes.run`` order (by its results.json's roles): the
    one its headline comparison (``improvement_pct``) is about."""
    from robustgame.results.report import robust_order, scheme_roles

    run = Run(run_dir)
    roles = scheme_roles(run.config.schemes.run, run.results.get("roles"))
    robust = robust_order(run.config.schemes.run, roles)
    if not robust:
        raise UnknownComponentError(f"run {run.path} trained no robust scheme (roles: {roles}); name one with --scheme")
    return robust[0]


def export_forecaster(run_dir: str | Path, scheme: str | None, path: str | Path, *, force: bool = False) -> Path:
    """Write ``scheme``'s forecaster of a finished run to ``path`` as a self-describing file
    (``scheme=None``: the run's :func:`headline_scheme`).

    Raises:
        ConfigError: ``scheme`` is not a plain name; ``path`` is a file a run folder's own
            (``results.json``, a model file, ...: never overwritten), or exists and ``force`` is false.
    """
    import shutil

    from robustgame.atomic_io import atomic_path
    from robustgame.runner.rundir import RunDir

    if scheme is None:
        scheme = headline_scheme(run_dir)
    if not isinstance(scheme, str) or not scheme or "/" in scheme or "\\" in scheme or scheme.startswith("."):
        raise ConfigError(f"--scheme {scheme!r} is not a scheme name (a plain name such as robust_pgd)")
    out = Path(path)
    _refuse_run_file(out)
    if out.exists() and not force:
        raise ConfigError(f"{out} exists; choose another -o, or pass --force to replace it")
    src = RunDir(run_dir).model_path(scheme)
    if not src.is_file():
        run = Run(run_dir)
        raise UnknownComponentError(f"run {run.path} has no saved forecaster {scheme!r} (models/{scheme}.pt); schemes: "
                       f"{run.config.schemes.run}")
    load_forecaster(src)  # refuse to export something that does not load
    with atomic_path(out) as tmp:
        shutil.copyfile(src, tmp)
    return out


def _refuse_run_file(path: Path) -> None:
    """Refuse ``path`` if it is one of the files of a run folder (a finished run's results would
    be destroyed): a name the runner writes, in a folder that holds a run."""
    from robustgame.runner.rundir import RunDir

    folder = path.parent if path.parent.name != RunDir.MODELS else path.parent.parent
    rd = RunDir(folder)
    ours = {Path(n).parts[0] for n in RunDir.OUTPUT_FILES} | {RunDir.LOCK, RunDir.STARTED, RunDir.ERROR}
    if rd.holds_run() and (path.parent == rd.path / RunDir.MODELS or path.name in ours):
        raise ConfigError(f"{path} is a file of the run in {folder}; export to a file outside the run folder")
