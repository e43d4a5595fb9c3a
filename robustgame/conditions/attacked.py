"""The attacked conditions: the histories perturbed inside the threat model (design §4, §6).

``adversarial`` is the paper's Synthetic Adversarial set: the final adversary of the ``robust``
game applied to the original test set, the same histories for every scheme. ``attack`` is a
fresh, strong per-sample attack on *each* scheme's frozen forecaster: the condition that
measures robustness.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch

from robustgame import keys
from robustgame.conditions.base import ConditionBase, prepared_split
from robustgame.errors import ConfigError
from robustgame.options import check_ranges
from robustgame.registry import register
from robustgame.scoring import attack_histories, prepare_condition
from robustgame.seeding import seed_for

if TYPE_CHECKING:
    from robustgame.context import RunView

__all__ = ["Adversarial", "Attack", "AttackConfig", "ATTACK_NORMS"]

#: The step norms of the attack's ensemble.
ATTACK_NORMS: tuple[str, ...] = ("sign", "l2")

#: The scheme whose final adversary ``adversarial`` applies (the paper's game).
GAME_SCHEME = "robust"


@register("condition", "adversarial")
class Adversarial(ConditionBase):
    """The paper's Synthetic Adversarial set: the ``robust`` game's final adversary θa* on the
    original test set (what that scheme left under ``"adversary"``)."""

    label = "Synthetic Adversarial"
    splits = ("test",)

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        if GAME_SCHEME not in cfg.schemes.run:
            raise ConfigError(f"evaluation.conditions has {name!r} (the final adversary of the {GAME_SCHEME!r} game) "
                              f"but schemes.run has no {GAME_SCHEME!r}; add the scheme or remove the condition")

    def prepare(self, ctx: "RunView", cache: dict[str, Any]) -> Any:
        exp = ctx.exp
        adversary = exp.adversary(ctx.left(GAME_SCHEME, "adversary"), eval_mode=True)
        # the truth's plan cost is the clean test set's
        return prepare_condition(prepared_split(ctx, cache, "test"), exp.controller, adversary,
                                 exp.cfg.evaluation.batch_size)


@dataclass
class AttackConfig:
    """The ``attack`` condition: a fresh per-sample attack on each scheme's frozen forecaster,
    on the original test set, under the run's threat model (box ``adversary.bound``·σ_H on the
    adversary's channels, −λa‖δ/σ_H‖² inside it). An ensemble: every norm in ``norms``, each
    with ``restarts`` random starts of ``steps`` steps; each sample keeps its worst case.

    Attributes:
        steps: ascent steps per start.
        restarts: random starts per norm.
        norms: ``sign`` (ℓ∞ steepest ascent) and/or ``l2`` steps.
        step_size: in units of σ_H (``None``: 2.5·bound/steps).
    """

    steps: int = 50
    restarts: int = 2
    norms: list[str] = field(default_factory=lambda: list(ATTACK_NORMS))
    step_size: float | None = None


@register("condition", "attack")
class Attack(ConditionBase):
    """A fresh, strong per-sample attack on each scheme's frozen forecaster (the ``attack`` section)."""

    label = "Fresh attack"
    splits = ("test",)
    needs_bound = True
    options_class = AttackConfig

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        opts = cfg.section(cls.section or name)
        check_ranges(name, opts, positive=("steps", "restarts"), positive_or_none=("step_size",))
        for norm in opts.norms:
            if norm not in ATTACK_NORMS:
                raise ConfigError(f"{name}.norms: unknown norm {norm!r}; norms: {list(ATTACK_NORMS)}")
        if not opts.norms:
            raise ConfigError(f"{name}.norms is empty; give at least one of {list(ATTACK_NORMS)}")

    def prepare(self, ctx: "RunView", cache: dict[str, Any]) -> Any:
        return prepared_split(ctx, cache, "test")

    def inputs(self, ctx: "RunView", scheme: str, forecaster: torch.nn.Module, shared: Any) -> Any:
        """The test set with ``history_adv`` from the strongest of the ensemble on this scheme."""
        exp, ac = ctx.exp, self.options
        games = [exp.game_cost(forecaster, exp.inner_max(steps=ac.steps, restarts=ac.restarts, norm=norm,
                                                         step_size=ac.step_size,
                                                         seed=seed_for(exp.cfg.seed, f"attack-{scheme}-{norm}")))
                 for norm in ac.norms]
        out = shared.clone(recurse=False)
        out.set(keys.HISTORY_ADV, attack_histories(games, shared, exp.cfg.evaluation.batch_size))
        return out
