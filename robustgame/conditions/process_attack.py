"""``process_attack``: a fresh per-sample attack on the data-generating process (design §7.4).

For datasets with a differentiable generator (ARIMA: windows regenerated from their
innovations, :mod:`robustgame.datasets.arima_torch`), the adversary moves each test window's
innovations of history *and* future together, w → w + σ z, inside the process budget
(:class:`~robustgame.adversaries.process.ProcessBudget`: a box |z_t| ≤ r, or an ℓ2 ball
‖z‖₂ ≤ r √D, z in units of the training innovations' std σ), to raise the reported cost of
*this* scheme's frozen forecaster: regret against the plan made on the perturbed future plus
λf‖(s_F' − ŝ_F)/σ_F‖², the forecast made from the perturbed history (design §4.5). It never
includes a history-perturbation penalty: what moved is the process, not the observation.

This is a threat model of its own beside the history box of design §6.1, not a change of it:
the standard ``attack`` condition is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch

from robustgame import keys
from robustgame.adversaries.process import ProcessAttack, ProcessBudget, ProcessCost, check_budget
from robustgame.conditions.base import ConditionBase, prepared_split
from robustgame.datasets.arima_torch import innovation_response, process_tensors
from robustgame.errors import ConfigError
from robustgame.options import check_ranges
from robustgame.registry import register, spec
from robustgame.scoring import prepare_condition
from robustgame.seeding import seed_for

if TYPE_CHECKING:
    from robustgame.context import RunView

__all__ = ["ProcessAttackConfig", "ProcessAttackCondition", "check_process_dataset", "split_process"]


def check_process_dataset(cfg: Any, where: str) -> None:
    """Refuse a run whose dataset has no differentiable generator (no ``arma_process`` method)."""
    if not hasattr(spec("dataset", cfg.dataset.name).factory, "arma_process"):
        raise ConfigError(f"{where} perturbs the data-generating process, but dataset {cfg.dataset.name!r} does not keep "
                          f"its generator's inputs (it has no arma_process method; the 'arima' dataset does)")


def split_process(dataset: Any, split: str, like: torch.Tensor) -> tuple[torch.Tensor, float]:
    """The impulse responses M ``[N, T, T-1]`` (float64, on ``like``'s device) of a split's windows,
    and its innovations' std σ."""
    p = process_tensors(dataset.arma_process(split), device=like.device)
    return innovation_response(p["alpha"], p["beta"], p["w"].shape[1]), float(p["sigma"])


@dataclass
class ProcessAttackConfig:
    """The ``process_attack`` condition's options.

    Attributes:
        budget: ``l2`` (‖δw‖₂ ≤ radius·σ·√D per window, D = H + F − 1; the per-window form of a
            Wasserstein-2 ball) or ``box`` (|δw_t| ≤ radius·σ at every step).
        radius: r, in units of the training distribution's innovation std σ.
        steps: ascent steps per start.
        restarts: random starts, besides the two constant ones (±r at every step).
        step_size: the ascent's step in units of σ per coordinate (``None``: 2.5·radius/steps in the box, the radius in the ℓ2 ball).
    """

    budget: str = "l2"
    radius: float = 1.0
    steps: int = 50
    restarts: int = 2
    step_size: float | None = None


@register("condition", "process_attack")
class ProcessAttackCondition(ConditionBase):
    """A fresh per-sample attack on the innovations of the test windows (history and future),
    against each scheme's frozen forecaster (module docstring)."""

    label = "Process attack"
    splits = ("test",)
    options_class = ProcessAttackConfig

    def __init__(self) -> None:
        super().__init__()
        self._size: dict[str, float] = {}

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        opts = cfg.section(cls.section or name)
        check_ranges(name, opts, positive=("radius", "steps"), non_negative=("restarts",),
                     positive_or_none=("step_size",))
        check_budget(name, opts.budget)
        check_process_dataset(cfg, f"evaluation.conditions' {name!r}")

    def prepare(self, ctx: "RunView", cache: dict[str, Any]) -> Any:
        test = prepared_split(ctx, cache, "test")
        response, sigma = split_process(ctx.exp.data.dataset, "test", test.get(keys.HISTORY))
        if response.shape[0] != test.batch_size[0]:
            raise ConfigError(f"{self.name}: the dataset's generator has {response.shape[0]} test windows, the test "
                              f"set {test.batch_size[0]}")
        return {"test": test, "response": response, "sigma": sigma}

    def inputs(self, ctx: "RunView", scheme: str, forecaster: torch.nn.Module, shared: Any) -> Any:
        """The test windows regenerated with this scheme's worst innovations (``history`` and
        ``future`` both moved), with the truth's plan cost of the moved futures."""
        exp, o = ctx.exp, self.options
        attack = ProcessAttack(ProcessBudget(o.budget, float(o.radius)), o.steps, o.restarts, o.step_size,
                               seed=seed_for(exp.cfg.seed, f"{self.name}-{scheme}"))
        game = exp.game_cost(forecaster, None)
        test, response, bs = shared["test"], shared["response"], exp.cfg.evaluation.batch_size
        parts, sizes = [], []
        for start in range(0, test.batch_size[0], bs):
            cost = ProcessCost(game, test[start:start + bs], response[start:start + bs], shared["sigma"])
            td, z = attack.attacked(cost)
            parts.append(td)
            sizes.append(attack.budget.size(z))
        self._size[scheme] = float(torch.cat(sizes).double().mean())
        return prepare_condition(torch.cat(parts), exp.controller, None, bs)

    def perturbed(self, inputs: Any) -> torch.Tensor | None:
        return inputs.get(keys.HISTORY).detach().cpu()

    def report(self) -> dict[str, Any]:
        o = self.options
        unit = ("||dw||_2 <= radius * sigma * sqrt(H + F - 1)" if o.budget == "l2" else "|dw_t| <= radius * sigma")
        return {"budget": o.budget, "radius": o.radius, "steps": o.steps, "restarts": o.restarts,
                "note": f"{self.label}: the innovations of history and future moved together ({unit}, radius "
                        f"{o.radius}), maximising the reported cost (regret against the moved future + lambda_f "
                        f"|s_F - s_F_hat|^2); no perturbation penalty.",
                "mean_size": dict(self._size)}
