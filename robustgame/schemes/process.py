"""``robust_process``: the forecaster against the per-sample inner maximisation over the
data-generating process (design §7.4).

The same rows as ``robust_pgd`` (the original rows, clean, plus ``schemes.n_added`` copies of
training rows, Random's), but the copies' adversary moves their *innovations*, history and
future together, inside the process budget (:mod:`robustgame.adversaries.process`), to
maximise the reported cost. Each outer step finds z* for the batch's attacked rows, holds it
fixed and takes one Adam step of the forecaster on the batch's mean cost (Danskin: the gradient
of the max is the gradient at the maximiser): the clean rows' 𝒥 and the attacked rows' cost at
their moved windows. The loop, checkpoint, minibatches, learning-rate schedule, weight averaging
and model selection are :class:`~robustgame.schemes.trainers.InnerMaxTrainer`'s; only its
``objective`` differs.

Model selection (``robust_process.validation: process``, the default) scores each check's
iterate on ``selection.data`` by its mean clean cost plus its mean cost under a
``selection.attack_steps``-step process attack in the scheme's own budget; ``standard`` uses the
built-in score (clean plus a history-box attack), which needs ``adversary.bound``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.adversaries.process import ProcessAttack, ProcessBudget, ProcessCost, check_budget
from robustgame.conditions.process_attack import check_process_dataset
from robustgame.datasets.arima_torch import arma11_torch, innovation_response, process_tensors
from robustgame.errors import ConfigError
from robustgame.options import check_ranges
from robustgame.registry import make, register
from robustgame.schemes.game_training import record_game, selection_for, training_set_with_costs
from robustgame.schemes.games import AttackedCopies
from robustgame.schemes.options import check_forecaster_steps, check_schedule_resume
from robustgame.schemes.rows import run_added_rows
from robustgame.schemes.selection import Selection
from robustgame.schemes.trainers import InnerMaxTrainer
from robustgame.scoring import per_sample_costs, prepare_condition
from robustgame.seeding import seed_for

if TYPE_CHECKING:
    from robustgame.context import ExperimentView, RunView

__all__ = ["ProcessInnerMaxConfig", "ProcessTrainer", "ProcessInnerMax", "ALPHA", "BETA", "VALIDATIONS", "process_sigma"]

#: Where the training set keeps each row's α and β (its impulse response's parameters).
ALPHA, BETA = ("process", "alpha"), ("process", "beta")

#: What model selection scores (module docstring).
VALIDATIONS: tuple[str, ...] = ("process", "standard")


@dataclass
class ProcessInnerMaxConfig:
    """The ``robust_process`` section.

    Attributes:
        budget: ``l2`` (‖δw‖₂ ≤ radius·σ·√D per window) or ``box`` (|δw_t| ≤ radius·σ), σ the
            training innovations' std, D = H + F − 1.
        radius: r, in units of σ.
        iterations, lr, batch_size, lr_schedule, ema_decay: the forecaster's steps, as in the
            ``pgd`` section (:class:`~robustgame.schemes.options.InnerMaxConfig`).
        steps: ascent steps of the inner maximisation per outer step.
        restarts: its random starts besides the two constant ones.
        step_size: its step in units of σ (``None``: 2.5·radius/steps in the box, the radius in the ℓ2 ball).
        validation: ``process`` or ``standard`` (module docstring).
    """

    budget: str = "l2"
    radius: float = 1.0
    iterations: int = 300
    lr: float = 1e-3
    steps: int = 7
    restarts: int = 0
    step_size: float | None = None
    batch_size: int | None = None
    lr_schedule: str = "constant"
    ema_decay: float | None = None
    validation: str = "process"


class ProcessTrainer(InnerMaxTrainer):
    """:class:`~robustgame.schemes.trainers.InnerMaxTrainer` with the process-level objective (its
    one overridden method, plus the attack's generator in the checkpoint).

    Args:
        game_cost: 𝒥 of the forecaster on clean histories (no adversary).
        data: the training set ``[N]`` with ``adv_mask``, the truth's plan costs and each row's
            α, β (:data:`ALPHA`, :data:`BETA`).
        cfg: the ``robust_process`` section.
        seed: seeds the minibatches.
        attack: the inner maximisation.
        sigma: the training innovations' std σ.
    """

    objective_name = "the process-level game cost at the inner maximiser"

    def __init__(self, game_cost, data: TensorDict, cfg: ProcessInnerMaxConfig, seed: int, attack: ProcessAttack,
                 sigma: float, selection: Selection | None = None) -> None:
        super().__init__(game_cost, data, cfg, seed, selection)
        self.attack = attack
        self.sigma = float(sigma)

    def _attacked(self, batch: TensorDict) -> tuple[TensorDict, TensorDict, ProcessCost | None]:
        mask = batch.get(keys.ADV_MASK)
        clean, adv = batch[~mask], batch[mask]
        if adv.batch_size[0] == 0:
            return clean, adv, None
        response = innovation_response(adv.get(ALPHA), adv.get(BETA), self.data.get(keys.HISTORY).shape[1]
                                       + self.data.get(keys.FUTURE).shape[1] - 1)
        return clean, adv, ProcessCost(self.game_cost, adv, response, self.sigma)

    def loss_at(self, batch: TensorDict, z: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """The batch's mean cost with the attacked rows' innovations moved by σ z ``[n_adv, D]``
        (held fixed): the clean rows' 𝒥 and the attacked rows' reported cost at their windows."""
        clean, adv, cost = self._attacked(batch)
        parts = []
        if clean.batch_size[0]:
            parts.append(self.game_cost(clean).get(keys.GAME_COST))
        attacked = None
        if cost is not None:
            attacked = cost.costs(z.detach())
            parts.append(attacked)
        loss = torch.cat(parts).mean()
        return loss, {"attacked_cost": float("nan") if attacked is None else float(attacked.detach().mean())}

    def objective(self, batch: TensorDict) -> tuple[torch.Tensor, dict[str, float]]:
        """The batch's mean cost at the attacked rows' maximiser z* (found, then held fixed)."""
        _, adv, cost = self._attacked(batch)
        if cost is None:
            return self.loss_at(batch, torch.zeros(0))
        z, _ = self.attack.maximize(cost)
        loss, logged = self.loss_at(batch, z)
        logged["innovation_size"] = float(self.attack.budget.size(z).mean())
        return loss, logged

    def _state(self) -> dict[str, Any]:
        state = super()._state()
        state["process_generator"] = self.attack.generator.get_state()
        return state

    def _load_state(self, state: dict[str, Any]) -> None:
        super()._load_state(state)
        self.attack.generator.set_state(state["process_generator"])


def process_sigma(exp: "ExperimentView") -> float:
    """σ, the std of the run's training innovations (the unit of the process budget)."""
    return float(_process_of(exp, {}, "train")["sigma"])


def _process_of(exp: "ExperimentView", dataset_args: dict[str, Any], split: str) -> dict[str, torch.Tensor]:
    """The generator's inputs of a split of the run's dataset made with ``dataset_args``'
    overrides (the main dataset object where there are none)."""
    if not dataset_args:
        ds = exp.data.dataset
    else:
        args = {**exp.cfg.dataset.args, **dataset_args}
        args.setdefault("seed", exp.cfg.seed)
        ds = make("dataset", exp.cfg.dataset.name, dtype=exp.cfg.dtype, **args)
    return process_tensors(ds.arma_process(split))


@register("scheme", "robust_process")
class ProcessInnerMax(AttackedCopies):
    """The forecaster against the per-sample inner maximisation over the innovations of history
    and future (module docstring), from the pre-trained forecaster."""

    label, color = "Robust (process)", "tab:olive"
    section = "robust_process"
    options_class = ProcessInnerMaxConfig
    resumable = ("iterations",)

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        o = cfg.section(cls.section)
        check_ranges(cls.section, o, positive=("radius", "iterations", "steps"), non_negative=("lr", "restarts"),
                     positive_or_none=("batch_size", "step_size"))
        check_budget(cls.section, o.budget)
        check_forecaster_steps(cls.section, o)
        if o.validation not in VALIDATIONS:
            raise ConfigError(f"{cls.section}.validation: unknown score {o.validation!r}; scores: {list(VALIDATIONS)}")
        check_process_dataset(cfg, f"scheme {name!r}")

    def check_resume(self, old: Any, new: Any, current: dict[str, Any] | None) -> None:
        check_schedule_resume(self.section, self.phase_name, old, new, current)

    def _process_options(self, exp: "ExperimentView") -> ProcessInnerMaxConfig:
        """The section that holds the ball and its attack's settings: this scheme's own (a
        scheme that trains against the same ball reads it from here)."""
        return self.options

    def budget(self, exp: "ExperimentView") -> ProcessBudget:
        """The ball (or box) the inner maximisation moves the innovations in."""
        o = self._process_options(exp)
        return ProcessBudget(o.budget, float(o.radius))

    def training_set(self, exp: "ExperimentView") -> TensorDict:
        """``robust_pgd``'s rows (the original set, then Random's copies, flagged in ``adv_mask``)
        with each row's α and β."""
        td = super().training_set(exp)
        p = _process_of(exp, {}, "train")
        n = p["alpha"].shape[0]
        idx = torch.cat([torch.arange(n), run_added_rows(exp).cpu()])
        td.set(ALPHA, p["alpha"][idx].to(td.device))
        td.set(BETA, p["beta"][idx].to(td.device))
        return td

    def _selection_data(self, exp: "ExperimentView") -> TensorDict:
        """``selection.data`` with the truth's plan costs, as the conditions score it."""
        return prepare_condition(exp.data_ref(exp.cfg.selection.data, "selection.data"), exp.controller, None,
                                 exp.cfg.evaluation.batch_size)

    def _process_attacked_score(self, exp: "ExperimentView", forecaster: torch.nn.Module, td: TensorDict):
        """``() -> float``: the mean cost of ``forecaster`` on ``td`` (:meth:`_selection_data`)
        under a ``selection.attack_steps``-step process attack in :meth:`budget` (0 with no
        steps), the same random starts at every check."""
        sel = exp.cfg.selection
        p = _process_of(exp, dict(sel.data.dataset), sel.data.split)
        h = td.get(keys.HISTORY)
        regenerated = arma11_torch(p["mu"], p["alpha"], p["beta"], p["w"], p["s0"])[:, :h.shape[1]]
        if regenerated.shape[0] != h.shape[0] or not torch.allclose(regenerated.to(h), h[..., 0], rtol=1e-5, atol=1e-5):
            raise ConfigError(f"{self.name}: the generator's inputs rebuilt for selection.data do not regenerate its "
                              f"histories")
        response = innovation_response(p["alpha"], p["beta"], p["w"].shape[1]).to(h.device)
        sigma = float(p["sigma"])
        steps = max(int(sel.attack_steps), 0)
        label, step_size = f"{self.phase_name}-validation", self._process_options(exp).step_size
        budget = self.budget(exp)

        def score() -> float:
            if steps == 0:
                return 0.0
            forecaster.eval()
            attack = ProcessAttack(budget, steps, 0, step_size, seed_for(exp.cfg.seed, label))
            _, v = attack.maximize(ProcessCost(exp.game_cost(forecaster, None), td, response, sigma))
            return float(v.double().mean())

        return score

    def _selection(self, exp: "ExperimentView", forecaster: torch.nn.Module, snapshot) -> Selection | None:
        sel = exp.cfg.selection
        if self.options.validation == "standard" or sel.data is None:
            return selection_for(exp, self.phase_name, forecaster, snapshot)
        td = self._selection_data(exp)
        attacked = self._process_attacked_score(exp, forecaster, td)
        kw = exp.cost_kwargs()

        def score() -> float:
            forecaster.eval()
            return float(per_sample_costs(forecaster, exp.controller, td, **kw)["cost"].mean()) + attacked()

        return Selection(score, snapshot, sel.every, sel.patience)

    def _trainer(self, exp: "ExperimentView", forecaster: torch.nn.Module, data: TensorDict,
                 attack: ProcessAttack) -> ProcessTrainer:
        """The outer loop that trains ``forecaster`` on ``data`` against ``attack`` (a scheme
        with another objective on the same ball returns its own trainer here)."""
        return ProcessTrainer(exp.game_cost(forecaster, None), data, self.options,
                              seed_for(exp.cfg.seed, f"{self.phase_name}-batches"), attack, process_sigma(exp))

    def run(self, ctx: "RunView") -> None:
        exp, name = ctx.exp, self.phase_name
        o = self._process_options(exp)
        f = exp.forecaster(ctx.models["pretrained"])
        attack = ProcessAttack(self.budget(exp), o.steps, o.restarts, o.step_size,
                               seed_for(exp.cfg.seed, f"{name}-inner"))
        trainer = self._trainer(exp, f, training_set_with_costs(exp, self), attack)
        trainer.selection = self._selection(exp, trainer.kept()["forecaster"], trainer.snapshot)
        ctx.run_steps(name, trainer)
        trainer.finalize()
        ctx.models[self.name] = f.state_dict()
        record_game(ctx, name, trainer)

    def diagnose(self, ctx: "RunView") -> dict[str, Any] | None:
        """The budget it trained in and how many steps it took (no equilibrium check of its own)."""
        return {"kind": "process-level inner maximisation", "budget": self.options.budget,
                "radius": self.options.radius,
                "iterations": int(ctx.logs.get(f"{self.phase_name}_iterations", 0))}
