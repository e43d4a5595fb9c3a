"""Training phases: MSE (pre-training and the baselines' fine-tuning) and the robust game.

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

from robustgame import keys
from robustgame.costs import GameCost
from robustgame.errors import InvalidInputError
from robustgame.runner.config import GameConfig, TrainConfig

__all__ = ["ADV_MASK", "MaskedAdversary", "MSETrainer", "GameTrainer", "true_plan_costs", "forecast_mse"]

#: Per-row flag ``[N]`` (bool) of the Robust scheme's training set: True for the rows the
#: adversary perturbs (the added examples), False for the original rows, which it leaves clean.
ADV_MASK = "adv_mask"


class MaskedAdversary(TensorDictModuleBase):
    """Apply an adversary only to the rows flagged in ``adv_mask`` (all rows if absent).

    The Robust scheme trains on the original set plus ``n_added`` adversarially perturbed
    copies of training histories; this wrapper lets one :class:`~robustgame.costs.GameCost`
    evaluate 𝒥 on that union, with s_H^adv = s_H (no penalty) on the original rows.
    """

    def __init__(self, adversary: TensorDictModuleBase, mask_key: str = ADV_MASK) -> None:
        super().__init__()
        self.adversary = adversary
        self.mask_key = mask_key
        self.in_keys = list(adversary.in_keys) + [mask_key]
        self.out_keys = list(adversary.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        history_key = self.adversary.in_keys[0]
        history = tensordict.get(history_key)
        perturbed = self.adversary(tensordict.clone(recurse=False)).get(self.adversary.out_keys[0])
        mask = tensordict.get(self.mask_key, None)
        if mask is not None:
            perturbed = torch.where(mask.reshape(-1, *([1] * (history.ndim - 1))), perturbed, history)
        tensordict.set(self.out_keys[0], perturbed)
        return tensordict


def forecast_mse(forecaster: TensorDictModuleBase, td: TensorDictBase, future_std: torch.Tensor) -> torch.Tensor:
    """Mean squared forecast error in units of the training futures' std (a scalar)."""
    forecast = forecaster(td.select(*forecaster.in_keys).clone(recurse=False)).get(forecaster.out_keys[0])
    err = (forecast - td.get(keys.FUTURE)) / future_std.to(forecast)
    return err.pow(2).mean()


@torch.no_grad()
def true_plan_costs(controller, td: TensorDictBase, batch_size: int = 4096) -> torch.Tensor:
    """J^C(u; x0, s_F) ``[N]`` of the plan made on the truth (it depends on neither player,
    so the game and the evaluation compute it once per data set)."""
    out = []
    for start in range(0, td.batch_size[0], batch_size):
        chunk = td[start:start + batch_size]
        x0, future = chunk.get(keys.X0), chunk.get(keys.FUTURE)
        _, u = controller.solve(x0, future)
        out.append(controller.control_cost(u, x0, future))
    return torch.cat(out)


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
        self.optimizer = torch.optim.Adam(forecaster.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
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


class GameTrainer:
    """The robust game: ``cfg.iterations`` solver steps on 𝒥, or fewer if both gradient norms
    fall below ``cfg.tol``.

    Args:
        game_cost: 𝒥 (its adversary should be a :class:`MaskedAdversary`).
        solver: a registered game solver over the forecaster's and adversary's parameters.
        data: the Robust training set ``[N]`` with ``adv_mask`` and the precomputed
            ``("game", "control_true_plan")``.
        cfg: the game section.
        seed: seeds the minibatch generator (unused for full-batch play).
    """

    def __init__(self, game_cost: GameCost, solver, data: TensorDict, cfg: GameConfig, seed: int) -> None:
        self.game_cost = game_cost
        self.solver = solver
        self.data = data
        self.cfg = cfg
        self.generator = torch.Generator().manual_seed(seed)
        self.iteration = 0
        self.converged_at: int | None = None
        self.log: dict[str, list[float]] = {}

    @property
    def total(self) -> int:
        return self.cfg.iterations

    @property
    def position(self) -> int:
        return self.iteration

    @property
    def done(self) -> bool:
        return self.iteration >= self.cfg.iterations or self.converged_at is not None

    def _batch(self) -> TensorDict:
        n = self.data.batch_size[0]
        if self.cfg.batch_size is None or self.cfg.batch_size >= n:
            return self.data
        idx = torch.randperm(n, generator=self.generator)[: self.cfg.batch_size].to(self.data.device)
        return self.data[idx]

    def step(self) -> dict[str, float]:
        """One solver step; returns the solver's log (𝒥, both gradient norms, ...)."""
        self.game_cost.forecaster.train()
        self.game_cost.adversary.train()
        batch = self._batch()

        def closure() -> torch.Tensor:
            return self.game_cost(batch).get(keys.LOSS_GAME)

        t0 = time.perf_counter()
        info = self.solver.step(closure)
        elapsed = time.perf_counter() - t0
        self.iteration += 1
        row = {k: float(v) for k, v in dict(info).items() if _is_number(v)}
        row["step_time_s"] = elapsed
        stats = getattr(self.game_cost.controller, "stats_dict", None)
        if callable(stats):  # what the controller's last solve did (active bounds, fallbacks), for the log
            for k, v in stats().items():
                if k in ("active_share", "fallback_rows", "pdas_iterations") and _is_number(v):
                    row[f"controller_{k}"] = float(v)
        _check_finite(row.get("game_cost", 0.0), "the game cost 𝒥", self.iteration)
        for k in set(self.log) | set(row):
            self.log.setdefault(k, [float("nan")] * (self.iteration - 1)).append(row.get(k, float("nan")))
        tol = self.cfg.tol
        if (tol is not None and self.iteration >= self.cfg.min_iterations
                and row.get("grad_norm_min", math.inf) < tol and row.get("grad_norm_max", math.inf) < tol):
            self.converged_at = self.iteration
        return row

    def state_dict(self) -> dict[str, Any]:
        return {"iteration": self.iteration, "converged_at": self.converged_at,
                "forecaster": self.game_cost.forecaster.state_dict(),
                "adversary": self.game_cost.adversary.state_dict(),
                "solver": self.solver.state_dict(), "generator": self.generator.get_state(), "log": self.log}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.iteration = int(state["iteration"])
        self.converged_at = None if state["converged_at"] is None else int(state["converged_at"])
        self.game_cost.forecaster.load_state_dict(state["forecaster"])
        self.game_cost.adversary.load_state_dict(state["adversary"])
        self.solver.load_state_dict(state["solver"])
        self.generator.set_state(state["generator"])
        self.log = {k: list(v) for k, v in state["log"].items()}


def _is_number(v: Any) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return True
    return isinstance(v, torch.Tensor) and v.numel() == 1
