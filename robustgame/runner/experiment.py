"""The experiment driver: SPEC §4's procedure, with checkpoints, resume and Ctrl-C.

Phases, in order (each one checkpointed when it ends, and every ``checkpoint.every_s``
seconds inside it):

1. ``pretrain`` — the forecaster, with MSE on the original training set;
2. ``finetune_<scheme>`` for each baseline — from the pre-trained forecaster, with MSE on the
   scheme's training set (Original: the original set; Data Added: plus ``n_added`` fresh draws;
   Random: plus ``n_added`` noisy copies of training histories);
3. ``robust`` — from the pre-trained forecaster, the game on the original set plus the same
   ``n_added`` training histories, which the adversary perturbs, with the configured solver;
4. ``evaluate`` — per-sample costs of every scheme on every test condition (the adversarial
   one uses the final adversary θa*);
5. ``equilibrium`` — :func:`robustgame.check_equilibrium` on the final Robust parameters;
6. the report: ``results.json``, ``table.md``, ``costs.png``, ``trajectories.png``, ``training.png``.

Every phase draws its random numbers from a generator seeded by the run's seed and the
phase's name, and an in-phase checkpoint saves that generator, the model, the optimiser or
solver state and the global RNG states; so ``resume=True`` ends with the same numbers as an
uninterrupted run. The first Ctrl-C lets the current step finish, saves and stops (a second
one stops at once, keeping the last checkpoint on disk).
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch
import yaml
from tensordict import TensorDict
from tqdm.auto import tqdm

from robustgame import keys
from robustgame.errors import ConfigError
from robustgame.runner import plots, report, stats
from robustgame.runner.build import (
    adversary_channels, build_adversary, build_controller, build_forecaster, build_game_cost, build_solver,
    load_data, seed_for,
)
from robustgame.runner.checkpoint import (
    atomic_write_json, atomic_write_text, load_checkpoint, rng_state, save_checkpoint, set_rng_state,
)
from robustgame.runner.config import BASELINES, ExperimentConfig, config_from_dict, load_config, safe_load
from robustgame.runner.evaluate import per_sample_costs, prepare_condition
from robustgame.runner.train import ADV_MASK, GameTrainer, MaskedAdversary, MSETrainer, true_plan_costs

__all__ = ["run_experiment", "RunInterrupted", "OUTPUT_FILES", "scheme_training_set", "added_rows"]

log = logging.getLogger("robustgame.runner")

#: The files a finished run leaves in its output directory.
OUTPUT_FILES = ("config.yaml", "results.json", "table.md", "costs.png", "trajectories.png", "training.png",
                "run.log", "checkpoints/latest.pt")
CHECKPOINT = "checkpoints/latest.pt"
_FORMAT_VERSION = 1


class RunInterrupted(KeyboardInterrupt):
    """The run stopped on Ctrl-C (or a requested stop) after saving a checkpoint."""

    def __init__(self, out_dir: Path, phase: str, position: int) -> None:
        super().__init__(f"interrupted in phase {phase!r} at step {position}; the checkpoint is in "
                         f"{out_dir / CHECKPOINT}. Continue with: robustgame run --out {out_dir} --resume")
        self.out_dir, self.phase, self.position = out_dir, phase, position


class _StopFlag:
    """SIGINT handler: the first Ctrl-C asks the loop to stop after the current step."""

    def __init__(self) -> None:
        self.requested = False

    @contextmanager
    def installed(self) -> Iterator["_StopFlag"]:
        if threading.current_thread() is not threading.main_thread():
            yield self
            return

        def handler(signum, frame):  # noqa: ARG001
            if self.requested:
                raise KeyboardInterrupt
            self.requested = True
            tqdm.write("Ctrl-C: finishing the current step, saving a checkpoint, then stopping "
                       "(press again to stop at once and keep the last checkpoint)")

        old = signal.signal(signal.SIGINT, handler)
        try:
            yield self
        finally:
            signal.signal(signal.SIGINT, old)


# -- the training sets of the schemes -----------------------------------------------------
def added_rows(n_train: int, n_added: int, seed: int) -> torch.Tensor:
    """Indices ``[n_added]`` of the training rows that Random copies with noise and Robust
    hands to the adversary: a seeded permutation, repeated if ``n_added > n_train``."""
    g = torch.Generator().manual_seed(seed)
    reps = math.ceil(n_added / n_train)
    return torch.cat([torch.randperm(n_train, generator=g) for _ in range(reps)])[:n_added]


def scheme_training_set(scheme: str, cfg: ExperimentConfig, splits: dict[str, TensorDict], normalizer,
                        channels: list[int] | None) -> TensorDict:
    """The training set of one scheme (SPEC §4); every scheme but Original has ``n_added``
    more rows than the original set, the originals first.

    Data Added and Random come from :mod:`robustgame.datasets.schemes`. Random's noisy copies
    and Robust's adversarial rows are copies of the *same* training rows (both drawn by
    :func:`added_rows` from one seed), so Random and Robust differ only in how those histories
    are perturbed and in the loss. Robust's set carries ``adv_mask`` (True on the added rows).
    """
    from robustgame.datasets.schemes import data_added, random_noise

    train = splits["train"].select(keys.HISTORY, keys.FUTURE, keys.X0)
    n = train.batch_size[0]
    n_added = n if cfg.schemes.n_added is None else cfg.schemes.n_added
    if scheme == "original":
        return train
    if scheme == "data_added":
        return data_added(train, splits["extra"], n_added)
    rows_seed = seed_for(cfg.seed, "added-rows")
    if scheme == "random":
        noise_channels = channels if cfg.schemes.noise_channels == "adversary" else None
        g = torch.Generator().manual_seed(rows_seed)  # random_noise draws the rows first, as added_rows does
        return random_noise(train.cpu(), n_added, normalizer, g, std=cfg.schemes.noise_std,
                            channels=noise_channels).to(train.device)
    if scheme == "robust":
        idx = added_rows(n, n_added, rows_seed).to(train.device)
        out = torch.cat([train, train[idx].clone()], dim=0)
        mask = torch.zeros(out.batch_size[0], dtype=torch.bool, device=out.device)
        mask[n:] = True
        out.set(ADV_MASK, mask)
        return out
    raise ConfigError(f"unknown scheme {scheme!r}")


# -- the driver ---------------------------------------------------------------------------
class _Run:
    def __init__(self, cfg: ExperimentConfig, out_dir: Path, progress: bool, stop_after: tuple[str, int] | None):
        self.cfg = cfg
        self.out = out_dir
        self.progress = progress
        self.stop_after = stop_after
        self.flag = _StopFlag()
        self.state: dict[str, Any] = {"version": _FORMAT_VERSION, "config": yaml.safe_dump(cfg.to_dict()),
                                      "done": [], "models": {}, "logs": {}, "timing": {}, "current": None,
                                      "evaluation": None, "equilibrium": None}

    # -- checkpoints ----------------------------------------------------------------------
    def save(self) -> None:
        save_checkpoint(self.out / CHECKPOINT, self.state)

    def load(self) -> None:
        state = load_checkpoint(self.out / CHECKPOINT)
        if state.get("version") != _FORMAT_VERSION:
            raise ConfigError(f"{self.out / CHECKPOINT} was written by another version of the runner "
                              f"(format {state.get('version')}, this one reads {_FORMAT_VERSION}); start a new run")
        self.state = state

    def _note(self, msg: str) -> None:
        log.info(msg)
        if self.progress:
            tqdm.write(msg)

    # -- one step-wise phase --------------------------------------------------------------
    def run_phase(self, name: str, trainer) -> None:
        cur = self.state["current"]
        elapsed_before = 0.0
        if cur is not None and cur["phase"] == name:
            trainer.load_state_dict(cur["trainer"])
            if trainer.position > trainer.total:
                raise ConfigError(f"phase {name!r} already ran {trainer.position} steps, more than the {trainer.total} "
                                  f"the configuration now asks for; resume with at least {trainer.position}")
            set_rng_state(cur["rng"])
            elapsed_before = float(cur["elapsed_s"])
            self._note(f"[{name}] resuming at step {trainer.position}/{trainer.total}")
        else:
            torch.manual_seed(seed_for(self.cfg.seed, name))
            np.random.seed(seed_for(self.cfg.seed, name) % 2**32)
        t0 = time.perf_counter()
        last_save = time.monotonic()

        def snapshot() -> None:
            self.state["current"] = {"phase": name, "trainer": trainer.state_dict(), "rng": rng_state(),
                                     "elapsed_s": elapsed_before + time.perf_counter() - t0}
            self.save()

        bar = tqdm(total=trainer.total, initial=trainer.position, desc=name, disable=not self.progress,
                   dynamic_ncols=True, leave=False)
        try:
            while not trainer.done:
                row = trainer.step()
                bar.update(1)
                if "game_cost" in row:
                    bar.set_postfix(J=f"{row['game_cost']:.4g}", gf=f"{row.get('grad_norm_min', float('nan')):.2e}",
                                    ga=f"{row.get('grad_norm_max', float('nan')):.2e}", refresh=False)
                    if trainer.position % 25 == 0 or trainer.position == 1:
                        log.info("[%s] step %d: %s", name, trainer.position,
                                 ", ".join(f"{k}={v:.6g}" for k, v in row.items()))
                else:
                    bar.set_postfix(loss=f"{row['loss']:.4g}", refresh=False)
                    log.info("[%s] epoch %d: loss=%.6g", name, trainer.position, row["loss"])
                stop = self.flag.requested or (self.stop_after is not None
                                               and self.stop_after == (name, trainer.position))
                if stop and not trainer.done:
                    snapshot()
                    raise RunInterrupted(self.out, name, trainer.position)
                if time.monotonic() - last_save >= self.cfg.checkpoint.every_s and not trainer.done:
                    snapshot()
                    last_save = time.monotonic()
        finally:
            bar.close()
        self.state["timing"][name] = elapsed_before + time.perf_counter() - t0
        self.state["current"] = None

    def finish_phase(self, name: str) -> None:
        self.state["done"].append(name)
        self.save()
        self._note(f"[{name}] done in {self.state['timing'].get(name, 0.0):.1f} s")
        if self.flag.requested or (self.stop_after is not None and self.stop_after == (name, -1)):
            raise RunInterrupted(self.out, name, -1)

    # -- the procedure --------------------------------------------------------------------
    def execute(self) -> dict[str, Any]:
        cfg = self.cfg
        if cfg.threads is not None:
            torch.set_num_threads(cfg.threads)
        need = ["train", "test"]
        if "ood" in cfg.conditions:
            need.append("ood")
        if "data_added" in cfg.schemes.run:
            need.append("extra")
        t0 = time.perf_counter()
        data = load_data(cfg, tuple(need))
        self.data = data
        self.state["timing"]["data"] = time.perf_counter() - t0
        controller = build_controller(cfg, data)
        self.controller = controller
        fstd = data.stat("future_std")
        chans = adversary_channels(cfg, data)
        done = self.state["done"]
        models = self.state["models"]
        logs = self.state["logs"]

        if "pretrain" not in done:
            f = build_forecaster(cfg, data)
            trainer = MSETrainer(f, data.splits["train"], cfg.pretrain, fstd, seed_for(cfg.seed, "pretrain-batches"))
            self.run_phase("pretrain", trainer)
            models["pretrained"] = f.state_dict()
            logs["pretrain"] = trainer.log
            self.finish_phase("pretrain")

        for scheme in [s for s in cfg.schemes.run if s in BASELINES]:
            phase = f"finetune_{scheme}"
            if phase in done:
                continue
            f = build_forecaster(cfg, data)
            f.load_state_dict(models["pretrained"])
            td = scheme_training_set(scheme, cfg, data.splits, data.normalizer, chans)
            trainer = MSETrainer(f, td, cfg.finetune, fstd, seed_for(cfg.seed, f"{phase}-batches"))
            self.run_phase(phase, trainer)
            models[scheme] = f.state_dict()
            logs[phase] = trainer.log
            self.finish_phase(phase)

        if "robust" not in done:
            game_cost, adversary, td = self._robust_setup(models["pretrained"], chans)
            solver = build_solver(cfg, game_cost.forecaster, adversary)
            trainer = GameTrainer(game_cost, solver, td, cfg.game, seed_for(cfg.seed, "robust-batches"))
            self.run_phase("robust", trainer)
            models["robust"] = game_cost.forecaster.state_dict()
            models["adversary"] = adversary.state_dict()
            logs["robust"] = trainer.log
            logs["robust_converged_at"] = trainer.converged_at
            logs["robust_iterations"] = trainer.iteration
            self.finish_phase("robust")

        if "evaluate" not in done:
            t0 = time.perf_counter()
            self.state["evaluation"] = self._evaluate()
            self.state["timing"]["evaluate"] = time.perf_counter() - t0
            self.finish_phase("evaluate")

        if "equilibrium" not in done:
            t0 = time.perf_counter()
            self.state["equilibrium"] = self._equilibrium(chans)
            self.state["timing"]["equilibrium"] = time.perf_counter() - t0
            self.finish_phase("equilibrium")

        return self._report()

    def _robust_setup(self, pretrained: dict, chans):
        cfg, data = self.cfg, self.data
        f = build_forecaster(cfg, data)
        f.load_state_dict(pretrained)
        adversary = build_adversary(cfg, data)
        game_cost = build_game_cost(cfg, data, f, MaskedAdversary(adversary), self.controller)
        td = scheme_training_set("robust", cfg, data.splits, data.normalizer, chans)
        td.set(keys.COST_TRUE_PLAN, true_plan_costs(self.controller, td, cfg.evaluation.batch_size))
        return game_cost, adversary, td

    def _forecaster(self, scheme: str):
        f = build_forecaster(self.cfg, self.data)
        f.load_state_dict(self.state["models"][scheme])
        f.eval()
        return f

    def _adversary(self):
        a = build_adversary(self.cfg, self.data)
        a.load_state_dict(self.state["models"]["adversary"])
        a.eval()
        return a

    def _condition_sets(self) -> dict[str, TensorDict]:
        cfg, data = self.cfg, self.data
        bs = cfg.evaluation.batch_size
        sets = {}
        for cond in cfg.conditions:
            if cond == "original":
                sets[cond] = prepare_condition(data.splits["test"], self.controller, None, bs)
            elif cond == "ood":
                sets[cond] = prepare_condition(data.splits["ood"], self.controller, None, bs)
            elif cond == "adversarial":
                sets[cond] = prepare_condition(data.splits["test"], self.controller, self._adversary(), bs)
            elif cond == "real":
                sets[cond] = prepare_condition(data.real, self.controller, None, bs)
        return sets

    def _evaluate(self) -> dict[str, dict[str, list[float]]]:
        cfg, data = self.cfg, self.data
        scale = cfg.game.scale_by_std
        sets = self._condition_sets()
        out: dict[str, dict[str, list[float]]] = {}
        for scheme in cfg.schemes.run:
            f = self._forecaster(scheme)
            out[scheme] = {}
            for cond, td in sets.items():
                res = per_sample_costs(
                    f, self.controller, td, cfg.game.lambda_f, cfg.game.lambda_a,
                    history_scale=data.stat("history_std") if scale else None,
                    future_scale=data.stat("future_std") if scale else None,
                    include_perturbation_penalty=cfg.evaluation.include_perturbation_penalty,
                    batch_size=cfg.evaluation.batch_size,
                )
                out[scheme][cond] = [float(v) for v in res["cost"].tolist()]
                log.info("[evaluate] %s on %s: mean %.6g", scheme, cond, float(res["cost"].mean()))
        return out

    def _equilibrium(self, chans) -> dict[str, Any]:
        cfg = self.cfg
        extra = {"iterations": int(self.state["logs"].get("robust_iterations", 0)),
                 "converged_at": self.state["logs"].get("robust_converged_at")}
        if not cfg.equilibrium.enabled:
            return {"skipped": True, **extra}
        try:
            from robustgame.solvers.equilibrium import check_equilibrium
        except ImportError as exc:
            log.warning("equilibrium check unavailable: %s", exc)
            return {"error": f"robustgame.check_equilibrium is unavailable: {exc}", **extra}
        game_cost, adversary, td = self._robust_setup(self.state["models"]["robust"], chans)
        adversary.load_state_dict(self.state["models"]["adversary"])
        n = td.batch_size[0]
        k = n if cfg.equilibrium.n_samples is None else min(n, cfg.equilibrium.n_samples)
        g = torch.Generator().manual_seed(seed_for(cfg.seed, "equilibrium-rows"))
        sub = td[torch.randperm(n, generator=g)[:k].to(td.device)]
        game_cost.forecaster.eval()
        adversary.eval()
        torch.manual_seed(seed_for(cfg.seed, "equilibrium"))

        def closure() -> torch.Tensor:
            return game_cost(sub).get(keys.LOSS_GAME)

        try:
            rep = check_equilibrium(closure, list(game_cost.forecaster.parameters()), list(adversary.parameters()),
                                    **cfg.equilibrium.options)
        except Exception as exc:  # a failed check must not lose a finished run's results
            log.exception("the equilibrium check failed")
            return {"error": f"{type(exc).__name__}: {exc}", "n_samples": k, **extra}
        d = rep.to_dict() if hasattr(rep, "to_dict") else dict(rep)
        d = {key: (v.tolist() if isinstance(v, torch.Tensor) else v) for key, v in d.items()}
        d.update({"n_samples": k, **extra})
        return d

    def _report(self) -> dict[str, Any]:
        cfg = self.cfg
        ev = self.state["evaluation"]
        method = cfg.evaluation.ci
        kw = {"n_resamples": cfg.evaluation.bootstrap_samples, "seed": cfg.seed} if method == "bootstrap" else {}
        schemes = {s: {c: stats.summarize(ev[s][c], method, **kw) for c in cfg.conditions} for s in cfg.schemes.run}
        timing = {k: float(v) for k, v in self.state["timing"].items()}
        timing["total"] = float(sum(v for k, v in timing.items()))
        results = report.build_results(cfg.to_dict(), schemes, dict(self.state["equilibrium"] or {}), timing,
                                       cfg.evaluation.alternative)
        atomic_write_json(self.out / "results.json", results)
        atomic_write_text(self.out / "table.md", report.format_table(results))
        plots.plot_costs(schemes, self.out / "costs.png", title=cfg.name)
        self._plot_trajectories()
        logs = self.state["logs"]
        mse = {"pretrain": logs.get("pretrain", {}).get("loss", [])}
        for s in BASELINES:
            if f"finetune_{s}" in logs:
                mse[s] = logs[f"finetune_{s}"]["loss"]
        plots.plot_training(logs.get("robust", {}), mse, self.out / "training.png", logs.get("robust_converged_at"))
        return results

    def _plot_trajectories(self) -> None:
        cfg, data = self.cfg, self.data
        base = data.splits["ood"] if "ood" in data.splits else data.splits["test"]
        K = min(cfg.evaluation.n_trajectories, base.batch_size[0])
        g = torch.Generator().manual_seed(seed_for(cfg.seed, "trajectory-examples"))
        idx = torch.randperm(base.batch_size[0], generator=g)[:K].to(base.device)
        td = base[idx]
        x0, future = td.get(keys.X0), td.get(keys.FUTURE)
        fc, costs = {}, {}
        shown = [s for s in ("original", "random", "robust", "data_added") if s in cfg.schemes.run]
        with torch.no_grad():
            for s in shown:
                f = self._forecaster(s)
                pred = f(td.select(*f.in_keys).clone(recurse=False)).get(f.out_keys[0])
                _, u = self.controller.solve(x0, pred)
                fc[s] = pred.detach().cpu().double().numpy()
                costs[s] = self.controller.control_cost(u, x0, future).detach().cpu().double().numpy()
        names = list(getattr(data.info, "channel_names", []) or [])
        plots.plot_trajectories(td.get(keys.HISTORY).cpu().double().numpy(), future.cpu().double().numpy(), fc, costs,
                                self.out / "trajectories.png", names, title=f"{cfg.name}: OoD examples")


@contextmanager
def _file_log(path: Path) -> Iterator[None]:
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    old = log.level
    log.setLevel(logging.INFO)
    try:
        yield
    finally:
        log.removeHandler(handler)
        handler.close()
        log.setLevel(old)


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else k)
        return out
    return [] if a == b else [f"{prefix}: {b!r} (saved) vs {a!r} (given)"]


#: Settings a resumed run may change (``robustgame run --out DIR --resume key=value``), with the
#: phase whose work they affect: a change is refused once that phase is done. Everything else
#: would make the finished phases disagree with the configuration.
RESUMABLE: dict[str, str | None] = {
    "game.iterations": "robust", "game.tol": "robust", "game.min_iterations": "robust",
    "equilibrium.enabled": "equilibrium", "equilibrium.n_samples": "equilibrium", "equilibrium.options": "equilibrium",
    "checkpoint.every_s": None, "threads": None, "evaluation.batch_size": None, "evaluation.n_trajectories": None,
}


def _changed_paths(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict) and not prefix.endswith("options"):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _changed_paths(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else k)
        return out
    return [] if a == b else [prefix]


def _resume_overrides(saved: ExperimentConfig, overrides: list[str], state: dict[str, Any]
                      ) -> tuple[ExperimentConfig, list[str]]:
    """Apply overrides to a saved run's configuration, allowing only :data:`RESUMABLE` keys
    whose phase has not finished (e.g. more or fewer game iterations for an unfinished game)."""
    from robustgame.runner.config import apply_overrides

    new = config_from_dict(apply_overrides(saved.to_dict(), overrides))
    old_d, new_d = saved.to_dict(), new.to_dict()
    changed = _changed_paths(new_d, old_d)
    bad = [k for k in changed if k not in RESUMABLE]
    if bad:
        raise ConfigError(f"a resumed run cannot change {', '.join(bad)} (finished phases depend on it); resumable "
                          f"settings: {', '.join(RESUMABLE)}. Start a new run with --out elsewhere instead")
    late = [k for k in changed if RESUMABLE[k] is not None and RESUMABLE[k] in state["done"]]
    if late:
        raise ConfigError(f"cannot change {', '.join(late)} on resume: phase {RESUMABLE[late[0]]!r} is already done")
    cur = state.get("current")
    if cur is not None and cur["phase"] == "robust" and int(cur["trainer"]["iteration"]) > new.game.iterations:
        raise ConfigError(f"phase 'robust' already ran {int(cur['trainer']['iteration'])} steps, more than "
                          f"game.iterations={new.game.iterations}; resume with at least that many")

    def get(d, path):
        for part in path.split("."):
            d = d[part]
        return d

    return new, [f"{k}: {get(old_d, k)!r} -> {get(new_d, k)!r}" for k in changed]


def run_experiment(
    config: ExperimentConfig | str | Path | None,
    out_dir: str | Path,
    *,
    overrides: tuple[str, ...] | list[str] = (),
    resume: bool = False,
    progress: bool = True,
    stop_after: tuple[str, int] | None = None,
) -> dict[str, Any]:
    """Run (or, with ``resume``, continue) an experiment and write its outputs in ``out_dir``.

    Args:
        config: an :class:`ExperimentConfig` or a YAML path; with ``resume`` it may be ``None``
            (the run's saved ``config.yaml`` is used) and otherwise must equal the saved one.
        out_dir: the output directory (see :data:`OUTPUT_FILES`).
        overrides: ``key.sub=value`` strings applied to a YAML ``config``; with ``resume`` and
            no ``config``, changes to the saved configuration, limited to :data:`RESUMABLE`
            settings whose phase is not done (e.g. ``game.iterations=300`` to end an unfinished
            game sooner or later).
        resume: continue from ``out_dir``'s checkpoint.
        progress: show progress bars (𝒥 and gradient norms in the game's bar).
        stop_after: ``(phase, step)`` — behave as if Ctrl-C were pressed after that step
            (``step=-1``: at the end of the phase); for tests of resume.

    Returns:
        the contents of ``results.json``.

    Raises:
        RunInterrupted: on Ctrl-C or ``stop_after``, after the checkpoint is saved.
        ConfigError: an invalid configuration, or ``out_dir`` holding another run.
    """
    out = Path(out_dir)
    saved_cfg = out / "config.yaml"
    ckpt = out / CHECKPOINT
    resume_overrides: list[str] = []
    if isinstance(config, (str, Path)):
        config = load_config(config, list(overrides))
    elif overrides:
        if not (resume and config is None):
            raise ConfigError("overrides apply to a configuration file (or, with resume, to the saved one); apply "
                              "them to the ExperimentConfig instead")
        resume_overrides = list(overrides)
    changes: list[str] = []
    if resume:
        if not ckpt.is_file() or not saved_cfg.is_file():
            raise ConfigError(f"cannot resume: {out} has no {CHECKPOINT} and config.yaml; start the run without --resume")
        saved = config_from_dict(safe_load(saved_cfg.read_text()))
        if config is not None and config.to_dict() != saved.to_dict():
            diffs = _diff(config.to_dict(), saved.to_dict())
            raise ConfigError(f"the configuration differs from the one {out} was started with: {'; '.join(diffs[:8])}. "
                              f"Resume without CONFIG (or with the same one and overrides), or use a new --out")
        config = saved
        if resume_overrides:
            config, changes = _resume_overrides(saved, resume_overrides, load_checkpoint(ckpt))
    else:
        if config is None:
            raise ConfigError("a configuration is needed to start a run (only --resume can do without one)")
        if ckpt.exists() or (out / "results.json").exists():
            raise ConfigError(f"{out} already holds a run; pass --resume to continue it, or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    (out / "checkpoints").mkdir(exist_ok=True)
    run = _Run(config, out, progress, stop_after)
    with _file_log(out / "run.log"):
        if resume:
            run.load()
            log.info("resuming %s (done: %s)", out, ", ".join(run.state["done"]) or "nothing")
            if changes:
                atomic_write_text(saved_cfg, yaml.safe_dump(config.to_dict(), sort_keys=False))
                run.state["config"] = yaml.safe_dump(config.to_dict())
                log.info("resumed with changed settings: %s", "; ".join(changes))
        else:
            atomic_write_text(saved_cfg, yaml.safe_dump(config.to_dict(), sort_keys=False))
            log.info("starting %s in %s", config.name, out)
        with run.flag.installed():
            try:
                results = run.execute()
            except RunInterrupted as exc:
                log.info("%s", exc)
                raise
            except KeyboardInterrupt:
                log.info("interrupted at once; the last checkpoint in %s is kept", ckpt)
                raise
        log.info("finished: results in %s", out / "results.json")
    return results
