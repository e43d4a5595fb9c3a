"""``robust_union``: the forecaster against two threat models at once, the box on the observed
history (``robust_pgd``'s) and the ball on the innovations of history and future
(``robust_process``'s) (design §7.4).

The two pull a forecaster opposite ways: an adversary on the observed history rewards trusting
the newest values less, one on the innovations rewards trusting them more. Trained against one,
a forecaster loses to the other (a closed-loop configuration shows it: ``robust_pgd`` is the
most robust to the closed-loop attack and ``robust_process`` on noisier series). Training on the
union of the two sets is the multiple-perturbation adversarial training of Tramèr & Boneh
(NeurIPS 2019); of their strategies this scheme offers the average (``combine: mean``, the
default: every attacked row's cost is the mean of its cost at the history maximiser δ* and at
the innovations maximiser z*) and the max (``combine: max``: the larger of the two per row).
The mean is the default because the two costs have different scales, and under the max one
threat would set most rows' gradient.

The rows are ``robust_pgd``'s (the original rows clean, plus ``schemes.n_added`` copies of
training rows, attacked). The two attacks are the two schemes' own, read from their sections:
the box from ``pgd`` (``steps``, ``restarts``, ``step_size``, ``bound``), the ball from
``robust_process`` (``budget``, ``radius``, ``steps``, ``restarts``, ``step_size``); this
scheme's own section holds only the forecaster's steps and ``combine``. Model selection scores
the clean validation cost plus its cost under each attack (the built-in score's history attack
and ``robust_process``'s process attack).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.adversaries.process import ProcessAttack
from robustgame.errors import ConfigError
from robustgame.options import check_ranges
from robustgame.registry import register, spec
from robustgame.schemes.game_training import validation_score
from robustgame.schemes.options import check_forecaster_steps
from robustgame.schemes.process import ProcessInnerMax, ProcessTrainer, process_sigma
from robustgame.schemes.selection import Selection
from robustgame.seeding import seed_for

if TYPE_CHECKING:
    from robustgame.context import ExperimentView, RunView

__all__ = ["UnionInnerMaxConfig", "UnionTrainer", "UnionInnerMax", "COMBINES"]

#: How an attacked row's two costs become one (module docstring).
COMBINES: tuple[str, ...] = ("mean", "max")


@dataclass
class UnionInnerMaxConfig:
    """The ``robust_union`` section (the two attacks are read from ``pgd`` and ``robust_process``).

    Attributes:
        iterations, lr, batch_size, lr_schedule, ema_decay: the forecaster's steps, as in the
            ``pgd`` section (:class:`~robustgame.schemes.options.InnerMaxConfig`).
        combine: ``mean`` or ``max`` of an attacked row's two costs (module docstring).
    """

    iterations: int = 300
    lr: float = 1e-3
    batch_size: int | None = None
    lr_schedule: str = "constant"
    ema_decay: float | None = None
    combine: str = "mean"


class UnionTrainer(ProcessTrainer):
    """:class:`~robustgame.schemes.process.ProcessTrainer` whose attacked rows also meet the
    history box: their cost is the ``combine`` of 𝒥 at the box's maximiser δ* (``history_cost``,
    𝒥 with a per-sample maximiser, as ``robust_pgd`` trains on) and the reported cost at the
    innovations' maximiser z*. Both maximisers are found, then held fixed (Danskin).

    Args:
        game_cost: 𝒥 of the forecaster on clean histories (no adversary).
        history_cost: 𝒥 of the same forecaster with the history box's per-sample maximiser.
        combine: ``mean`` or ``max``.
        (the others: :class:`~robustgame.schemes.process.ProcessTrainer`'s)
    """

    objective_name = "the union game cost (history box and innovations ball) at the inner maximisers"

    def __init__(self, game_cost, history_cost, data: TensorDict, cfg: UnionInnerMaxConfig, seed: int,
                 attack: ProcessAttack, sigma: float, combine: str) -> None:
        super().__init__(game_cost, data, cfg, seed, attack, sigma)
        self.history_cost = history_cost
        self.combine = combine

    def objective(self, batch: TensorDict) -> tuple[torch.Tensor, dict[str, float]]:
        """The batch's mean cost: the clean rows' 𝒥 and the attacked rows' combined cost ``[n_adv]``."""
        clean, adv, cost = self._attacked(batch)
        if cost is None:
            return self.loss_at(batch, torch.zeros(0))
        z, _ = self.attack.maximize(cost)
        process = cost.costs(z.detach())
        history = self.history_cost(adv).get(keys.GAME_COST)
        both = torch.stack([history, process])
        attacked = both.mean(0) if self.combine == "mean" else both.max(0).values
        parts = [self.game_cost(clean).get(keys.GAME_COST)] if clean.batch_size[0] else []
        loss = torch.cat([*parts, attacked]).mean()
        return loss, {"attacked_cost": float(attacked.detach().mean()),
                      "history_cost": float(history.detach().mean()),
                      "process_cost": float(process.detach().mean()),
                      # the share of attacked rows whose larger cost is the history box's
                      "history_worse": float((history > process).double().mean()),
                      "innovation_size": float(self.attack.budget.size(z).mean())}

    def _state(self) -> dict[str, Any]:
        state = super()._state()
        state["history_generator"] = self.history_cost.adversary.generator.get_state()
        return state

    def _load_state(self, state: dict[str, Any]) -> None:
        super()._load_state(state)
        self.history_cost.adversary.generator.set_state(state["history_generator"])


@register("scheme", "robust_union")
class UnionInnerMax(ProcessInnerMax):
    """The forecaster against the union of the history box and the innovations ball (module
    docstring), from the pre-trained forecaster, on ``robust_pgd``'s rows."""

    label, color = "Robust (union)", "tab:brown"  # cyan is the example plugin's TRADES
    section = "robust_union"
    options_class = UnionInnerMaxConfig
    needs_bound = True
    reads_sections = ("selection", "pgd", "robust_process")

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        o = cfg.section(cls.section)
        check_ranges(cls.section, o, positive=("iterations",), non_negative=("lr",), positive_or_none=("batch_size",))
        check_forecaster_steps(cls.section, o)
        if o.combine not in COMBINES:
            raise ConfigError(f"{cls.section}.combine: unknown {o.combine!r}; choose one of {list(COMBINES)} (the "
                              f"mean or the larger of an attacked row's two costs)")
        # the two attacks are the two schemes', so their sections must be valid as those schemes read them
        for scheme in ("robust_pgd", "robust_process"):
            spec("scheme", scheme).factory.check_config(cfg, f"{scheme} (read by {name!r})")

    def _process_options(self, exp: "ExperimentView") -> Any:
        return exp.cfg.section("robust_process")

    def _selection(self, exp: "ExperimentView", forecaster: torch.nn.Module, snapshot) -> Selection | None:
        """Clean plus history-attacked validation cost (the built-in score) plus the cost under
        ``robust_process``'s validation process attack."""
        sel = exp.cfg.selection
        if sel.data is None:
            return None
        td = self._selection_data(exp)  # prepared once for both terms
        standard = validation_score(exp, self.phase_name, td)
        process = self._process_attacked_score(exp, forecaster, td)
        return Selection(lambda: standard(forecaster) + process(), snapshot, sel.every, sel.patience)

    def _trainer(self, exp: "ExperimentView", forecaster: torch.nn.Module, data: TensorDict,
                 attack: ProcessAttack) -> UnionTrainer:
        """:class:`UnionTrainer`, the history box built from the ``pgd`` section."""
        pc = exp.cfg.section("pgd")
        pgd = exp.inner_max(steps=pc.steps, restarts=pc.restarts, norm="sign", step_size=pc.step_size,
                            seed=seed_for(exp.cfg.seed, f"{self.phase_name}-history"), bound=pc.bound)
        return UnionTrainer(exp.game_cost(forecaster, None), exp.game_cost(forecaster, pgd), data, self.options,
                            seed_for(exp.cfg.seed, f"{self.phase_name}-batches"), attack, process_sigma(exp),
                            self.options.combine)

    def diagnose(self, ctx: "RunView") -> dict[str, Any] | None:
        """The two threat models it trained against and how many steps it took."""
        rp = self._process_options(ctx.exp)
        return {"kind": "union of the history box and the innovations ball", "combine": self.options.combine,
                "history_bound": ctx.cfg.section("pgd").bound, "budget": rp.budget, "radius": rp.radius,
                "iterations": int(ctx.logs.get(f"{self.phase_name}_iterations", 0))}
