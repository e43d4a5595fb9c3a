"""Trainers: MSE (pre-training and the baselines' fine-tuning), the paper's game, and the
forecaster against the per-sample inner maximisation (``robust_pgd``).

Each phase is an object with ``step()`` (one epoch, or one solver step), ``done``, and
``state_dict()``/``load_state_dict()`` holding everything needed to continue bit for bit:
model parameters, optimiser or solver state, the phase's own random generator and its log.
The experiment driver checkpoints these between steps, so a resumed run repeats an
uninterrupted one.
"""

from __future__ import annotations

import math
import time
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from robustgame import keys
from robustgame.costs import GameCost
from robustgame.errors import InvalidInputError
from robustgame.schemes.options import GameConfig, InnerMaxConfig, TrainConfig
from robustgame.schemes.selection import Selection

__all__ = ["MSETrainer", "GameTrainer", "InnerMaxTrainer", "forecast_mse"]


def forecast_mse(forecaster: TensorDictModuleBase, td: TensorDictBase, future_std: torch.Tensor) -> torch.Tensor:
    """Mean squared forecast error in units of the training futures' std (a scalar)."""
    forecast = forecaster(td.select(*forecaster.in_keys).clone(recurse=False)).get(forecaster.out_keys[0])
    err = (forecast - td.get(keys.FUTURE)) / future_std.to(forecast)
    return err.pow(2).mean()


@torch.no_grad()
def _check_finite(value: float, what: str, step: int) -> None:
    if not math.isfinite(value):
        raise InvalidInputError(
            f"{what} became {value} at step {step}: lower the learning rate, check the data's scale, or raise λa "
            f"so the adversary cannot grow without bound"
        )


class MSETrainer:
    """Adam on the forecast MSE, for ``cfg.epochs`` epochs of (shuffled) minibatches.

    Args:
        forecaster: the module to train (in place).
        data: TensorDict ``[N]`` with ``history`` and ``future``.
        cfg: epochs, learning rate, batch size, weight decay.
        future_std: per-channel stds ``[q]`` the error is divided by.
        seed: seeds the shuffling generator of this phase.
    """

    def __init__(self, forecaster: TensorDictModuleBase, data: TensorDict, cfg: TrainConfig,
                 future_std: torch.Tensor, seed: int) -> None:
        self.forecaster = forecaster
        self.data = data
        self.cfg = cfg
        self.future_std = future_std
        # foreach: the same numbers as the per-tensor loop (tested), a quarter less time per step
        self.optimizer = torch.optim.Adam(forecaster.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay,
                                          foreach=True)
        self.generator = torch.Generator().manual_seed(seed)
        self.epoch = 0
        self.log: dict[str, list[float]] = {"epoch": [], "loss": []}

    @property
    def total(self) -> int:
        return self.cfg.epochs

    @property
    def position(self) -> int:
        return self.epoch

    @property
    def done(self) -> bool:
        return self.epoch >= self.cfg.epochs

    def step(self) -> dict[str, float]:
        """One epoch; returns ``{"loss": mean minibatch loss}``."""
        self.forecaster.train()
        n = self.data.batch_size[0]
        bs = n if self.cfg.batch_size is None else min(self.cfg.batch_size, n)
        order = torch.randperm(n, generator=self.generator).to(self.data.device)
        total, count = 0.0, 0
        for start in range(0, n, bs):
            batch = self.data[order[start:start + bs]]
            loss = forecast_mse(self.forecaster, batch, self.future_std)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            total += float(loss.detach()) * batch.batch_size[0]
            count += batch.batch_size[0]
        self.epoch += 1
        mean = total / count
        _check_finite(mean, "the MSE training loss", self.epoch)
        self.log["epoch"].append(float(self.epoch))
        self.log["loss"].append(mean)
        return {"loss": mean}

    def state_dict(self) -> dict[str, Any]:
        return {"epoch": self.epoch, "model": self.forecaster.state_dict(), "optimizer": self.optimizer.state_dict(),
                "generator": self.generator.get_state(), "log": self.log}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.epoch = int(state["epoch"])
        self.forecaster.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.log = {k: list(v) for k, v in state["log"].items()}


class _OuterLoop:
    """What both game trainers share: the step count, the log, model selection, and the
    checkpoint of the players (:meth:`players`) plus each trainer's own state (:meth:`_state`)."""

    def __init__(self, game_cost: GameCost, data: TensorDict, cfg, seed: int, selection: Selection | None) -> None:
        self.game_cost = game_cost
        self.data = data
        self.cfg = cfg
        self.generator = torch.Generator().manual_seed(seed)
        self.iteration = 0
        self.converged_at: int | None = None
        self.stopped_at: int | None = None
        self.selection = selection
        self.log: dict[str, list[float]] = {}

    def players(self) -> dict[str, torch.nn.Module]:
        """The modules that train (and that selection keeps)."""
        return {"forecaster": self.game_cost.forecaster}

    @property
    def total(self) -> int:
        return self.cfg.iterations

    @property
    def position(self) -> int:
        return self.iteration

    @property
    def done(self) -> bool:
        return self.iteration >= self.total or self.converged_at is not None or self.stopped_at is not None

    def _batch(self) -> TensorDict:
        return _draw_batch(self.data, self.cfg.batch_size, self.generator)

    def _record(self, row: dict[str, float], what: str) -> dict[str, float]:
        _check_finite(row.get("game_cost", 0.0), what, self.iteration)
        for k in set(self.log) | set(row):
            self.log.setdefault(k, [float("nan")] * (self.iteration - 1)).append(row.get(k, float("nan")))
        _select(self, row)
        return row

    def kept(self) -> dict[str, torch.nn.Module]:
        """The modules whose parameters the scheme keeps and model selection scores: the
        players themselves here; :class:`InnerMaxTrainer` may keep a moving average instead."""
        return self.players()

    def snapshot(self) -> dict[str, Any]:
        """The kept parameters now (what model selection keeps of an iterate)."""
        return {name: m.state_dict() for name, m in self.kept().items()}

    def finalize(self) -> None:
        """Load what the scheme keeps into the players: the iterate that model selection chose,
        else the kept modules' parameters at the last step."""
        best = None if self.selection is None else self.selection.best_state
        kept = self.kept()
        for name, m in self.players().items():
            if best is not None:
                m.load_state_dict(best[name])
            elif kept[name] is not m:
                m.load_state_dict(kept[name].state_dict())

    def _state(self) -> dict[str, Any]:
        return {}

    def _load_state(self, state: dict[str, Any]) -> None:
        pass

    def state_dict(self) -> dict[str, Any]:
        return {"iteration": self.iteration, "converged_at": self.converged_at, "stopped_at": self.stopped_at,
                **{name: m.state_dict() for name, m in self.players().items()},
                "generator": self.generator.get_state(), "log": self.log,
                "selection": None if self.selection is None else self.selection.state_dict(), **self._state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.iteration = int(state["iteration"])
        self.converged_at = None if state.get("converged_at") is None else int(state["converged_at"])
        self.stopped_at = None if state.get("stopped_at") is None else int(state["stopped_at"])
        for name, m in self.players().items():
            m.load_state_dict(state[name])
        self.generator.set_state(state["generator"])
        self.log = {k: list(v) for k, v in state["log"].items()}
        if self.selection is not None and state.get("selection") is not None:
            self.selection.load_state_dict(state["selection"])
        self._load_state(state)


class GameTrainer(_OuterLoop):
    """The robust game: ``cfg.iterations`` solver steps on 𝒥, or fewer if both gradient norms
    fall below ``cfg.tol`` (or model selection stops it).

    Args:
        game_cost: 𝒥 with the network adversary (rows with ``adv_mask`` False stay clean).
        solver: a registered game solver over the forecaster's and adversary's parameters.
        data: the Robust training set ``[N]`` with ``adv_mask`` and the precomputed
            ``("game", "control_true_plan")``.
        cfg: the game section.
        seed: seeds the minibatch generator (unused for full-batch play).
        selection: optional model selection on validation data.
    """

    def __init__(self, game_cost: GameCost, solver, data: TensorDict, cfg: GameConfig, seed: int,
                 selection: Selection | None = None) -> None:
        super().__init__(game_cost, data, cfg, seed, selection)
        self.solver = solver

    def players(self) -> dict[str, torch.nn.Module]:
        return {"forecaster": self.game_cost.forecaster, "adversary": self.game_cost.adversary}

    def step(self) -> dict[str, float]:
        """One solver step; returns the solver's log (𝒥, both gradient norms, ...)."""
        self.game_cost.forecaster.train()
        self.game_cost.adversary.train()
        batch = self._batch()

        last: dict[str, torch.Tensor] = {}

        def closure() -> torch.Tensor:
            out = self.game_cost(batch)
            last["penalty"] = out.get(keys.PERTURBATION_PENALTY)  # the adversary's size, for the log
            return out.get(keys.LOSS_GAME)

        t0 = time.perf_counter()
        info = self.solver.step(closure)
        elapsed = time.perf_counter() - t0
        self.iteration += 1
        row = {k: float(v) for k, v in dict(info).items() if _is_number(v)}
        row["step_time_s"] = elapsed
        if "penalty" in last:
            row["perturbation_penalty"] = float(last["penalty"].detach().mean())
        stats = getattr(self.game_cost.controller, "stats_dict", None)
        if callable(stats):  # what the controller's last solve did (active bounds, fallbacks), for the log
            for k, v in stats().items():
                if k in ("active_share", "fallback_rows", "pdas_iterations") and _is_number(v):
                    row[f"controller_{k}"] = float(v)
        tol = self.cfg.tol
        if (tol is not None and self.iteration >= self.cfg.min_iterations
                and row.get("grad_norm_min", math.inf) < tol and row.get("grad_norm_max", math.inf) < tol):
            self.converged_at = self.iteration
        return self._record(row, "the game cost 𝒥")

    def _state(self) -> dict[str, Any]:
        return {"solver": self.solver.state_dict()}

    def _load_state(self, state: dict[str, Any]) -> None:
        self.solver.load_state_dict(state["solver"])


class InnerMaxTrainer(_OuterLoop):
    """The forecaster against the per-sample inner maximisation (the ``robust_pgd`` scheme).

    Each step: draw the batch; ``game_cost`` (whose adversary is a per-sample maximiser)
    finds δ* for the rows flagged in ``adv_mask`` and evaluates 𝒥 there with δ* held fixed;
    one Adam step of the forecaster on that 𝒥 (Danskin's theorem: its gradient at the
    maximiser is the gradient of the max). With ``cfg.ema_decay`` it also keeps a moving
    average of the forecaster's parameters (:meth:`kept`), which model selection scores and
    :meth:`finalize` loads.

    Args:
        game_cost: 𝒥 with a per-sample maximiser as its adversary.
        data: the training set ``[N]`` with ``adv_mask`` and ``("game", "control_true_plan")``.
        cfg: the ``pgd`` section (iterations, lr, batch size).
        seed: seeds the minibatch generator.
        selection: optional model selection on validation data.
    """

    def __init__(self, game_cost: GameCost, data: TensorDict, cfg: InnerMaxConfig, seed: int,
                 selection: Selection | None = None) -> None:
        super().__init__(game_cost, data, cfg, seed, selection)
        self.optimizer = torch.optim.Adam(game_cost.forecaster.parameters(), lr=cfg.lr, foreach=True)
        # θ̄ ← d·θ̄ + (1 − d)·θ after each step (torch's own EMA; its first update copies θ).
        # Parameters only: the forecasters' buffers are fixed statistics, and averaging a constant
        # in floating point would not return it exactly.
        self.average = None if cfg.ema_decay is None else AveragedModel(
            game_cost.forecaster, multi_avg_fn=get_ema_multi_avg_fn(cfg.ema_decay), use_buffers=False)

    def kept(self) -> dict[str, torch.nn.Module]:
        """The forecaster's moving average with ``cfg.ema_decay``, else the forecaster itself."""
        return {"forecaster": self.game_cost.forecaster if self.average is None else self.average.module}

    def learning_rate(self, step: int) -> float:
        """The forecaster's learning rate at outer step ``step`` (0-based), from ``cfg.lr_schedule``.
        A function of the step alone, so a resumed run continues the schedule exactly."""
        if self.cfg.lr_schedule == "cosine":
            return self.cfg.lr * 0.5 * (1.0 + math.cos(math.pi * step / self.cfg.iterations))
        return self.cfg.lr

    def step(self) -> dict[str, float]:
        """One outer step; returns 𝒥 at δ*, the forecaster's gradient norm, the regret and the
        perturbation penalty."""
        forecaster = self.game_cost.forecaster
        forecaster.train()
        batch = self._batch()
        lr = self.learning_rate(self.iteration)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        t0 = time.perf_counter()
        loss, logged = self.objective(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_sq = sum(float(p.grad.detach().pow(2).sum()) for p in forecaster.parameters() if p.grad is not None)
        self.optimizer.step()
        if self.average is not None:
            self.average.update_parameters(forecaster)
        self.iteration += 1
        row = {"game_cost": float(loss.detach()), "grad_norm_min": math.sqrt(grad_sq), **logged,
               "lr": lr, "step_time_s": time.perf_counter() - t0}
        return self._record(row, self.objective_name)

    #: what :meth:`objective` is, in the error a non-finite value raises
    objective_name = "the game cost 𝒥 at the inner maximiser"

    def objective(self, batch: TensorDict) -> tuple[torch.Tensor, dict[str, float]]:
        """The scalar the forecaster's step descends on ``batch``, and the numbers to log beside
        it: 𝒥 at the per-sample maximiser δ* (found, then held fixed: Danskin). A scheme with
        its own objective on the same loop (checkpoints, schedule, averaging, selection)
        overrides this method only."""
        out = self.game_cost(batch)
        return out.get(keys.LOSS_GAME), {"regret": float(out.get(keys.REGRET).detach().mean()),
                                         "perturbation_penalty": float(out.get(keys.PERTURBATION_PENALTY).detach().mean())}

    def _state(self) -> dict[str, Any]:
        inner = getattr(self.game_cost.adversary, "generator", None)  # the maximiser's random starts
        return {"optimizer": self.optimizer.state_dict(),
                "inner_generator": None if inner is None else inner.get_state(),
                "average": None if self.average is None else self.average.state_dict()}

    def _load_state(self, state: dict[str, Any]) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        if self.average is not None:
            self.average.load_state_dict(state["average"])
        inner = getattr(self.game_cost.adversary, "generator", None)
        if inner is not None and state.get("inner_generator") is not None:
            inner.set_state(state["inner_generator"])


def _draw_batch(data: TensorDict, batch_size: int | None, generator: torch.Generator) -> TensorDict:
    n = data.batch_size[0]
    if batch_size is None or batch_size >= n:
        return data
    idx = torch.randperm(n, generator=generator)[:batch_size].to(data.device)
    return data[idx]


def _select(trainer, row: dict[str, float]) -> None:
    """Model selection after a step: score the iterate when due, log it, stop when told."""
    sel = trainer.selection
    if sel is None:
        return
    last = trainer.iteration >= trainer.total or trainer.converged_at is not None
    if sel.due(trainer.iteration, last):
        model = trainer.game_cost.forecaster
        was_training = model.training
        if sel.check(trainer.iteration, last):
            trainer.stopped_at = trainer.iteration
        model.train(was_training)
        row["validation_score"] = sel.history[-1][1]


def _is_number(v: Any) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return True
    return isinstance(v, torch.Tensor) and v.numel() == 1
