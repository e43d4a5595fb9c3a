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
from robustgame.scoring import attack_histories, per_sample_costs, prepare_condition, worst_case
from robustgame.seeding import seed_for

if TYPE_CHECKING:
    from robustgame.context import RunView

__all__ = ["Adversarial", "Attack", "AttackConfig", "ATTACK_NORMS", "ATTACK_MEMBERS", "ATTACK_OBJECTIVES"]

#: The step norms of the attack's PGD members.
ATTACK_NORMS: tuple[str, ...] = ("sign", "l2")

#: The members of the attack's ensemble: PGD with sign and ℓ2 steps, a gradient-free random
#: search over the box's vertices, and transfer (each sample's worst case found against the
#: other schemes' forecasters, re-scored on this one).
ATTACK_MEMBERS: tuple[str, ...] = (*ATTACK_NORMS, "random_search", "transfer")

#: What the attack maximises: the reported per-sample cost (penalty-free, design §4.5), or the
#: penalised payoff 𝒥_i (the −λa‖δ/σ_H‖² term included), which is then also what it reports.
ATTACK_OBJECTIVES: tuple[str, ...] = ("reported", "penalised")

#: The registered gradient-free adversary of the ``random_search`` member.
_SEARCH = "random_search"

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
    on the original test set, inside the run's threat model's box (``adversary.bound``·σ_H on
    the adversary's channels). An ensemble; each sample keeps its worst case over the members.

    Attributes:
        objective: ``reported`` (default): every member maximises, and the ensemble compares,
            the per-sample cost the table reports, J^C(û) − J^C(u) + λf‖s_F − ŝ_F‖² (design
            §4.5, §7.1); ``penalised``: the max player's payoff 𝒥_i, −λa‖δ/σ_H‖² included,
            which the condition then also reports (the table says so).
        members: any of ``sign`` and ``l2`` (PGD with ℓ∞ steepest-ascent or ℓ2 steps,
            ``restarts`` random starts of ``steps`` steps each), ``random_search`` (gradient
            free, ``queries`` evaluations per sample) and ``transfer`` (each sample's worst
            case found by the other members against the other schemes' forecasters,
            re-scored on this one; nothing with a single scheme).
        steps: ascent steps per PGD start.
        restarts: random starts per PGD member.
        step_size: PGD's step in units of σ_H (``None``: 2.5·bound/steps).
        queries: the random search's budget, evaluations of the cost per sample.
    """

    objective: str = "reported"
    members: list[str] = field(default_factory=lambda: list(ATTACK_MEMBERS))
    steps: int = 50
    restarts: int = 2
    step_size: float | None = None
    queries: int = 100


@register("condition", "attack")
class Attack(ConditionBase):
    """A fresh, strong per-sample attack on each scheme's frozen forecaster (the ``attack`` section).

    After every scheme's forecaster is loaded (:meth:`prepare_schemes`) it attacks each with the
    gradient-based and gradient-free members, so that :meth:`inputs` can add, for each scheme,
    the transfer member: the worst cases found against the others. :meth:`report` says what was
    maximised and, per scheme, how many samples each member won.
    """

    label = "Fresh attack"
    splits = ("test",)
    needs_bound = True
    options_class = AttackConfig

    def __init__(self) -> None:
        super().__init__()
        self._found: dict[str, dict[str, torch.Tensor]] = {}  # scheme -> member -> history_adv
        self._worst: dict[str, torch.Tensor] = {}  # scheme -> its worst case over its own members
        self._wins: dict[str, dict[str, int]] = {}
        self._means: dict[str, dict[str, float]] = {}

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        opts = cfg.section(cls.section or name)
        check_ranges(name, opts, positive=("steps", "restarts", "queries"), positive_or_none=("step_size",))
        if opts.objective not in ATTACK_OBJECTIVES:
            raise ConfigError(f"{name}.objective: unknown objective {opts.objective!r}; objectives: "
                              f"{list(ATTACK_OBJECTIVES)}")
        if not isinstance(opts.members, (list, tuple)) or not opts.members:
            raise ConfigError(f"{name}.members is empty; give at least one of {list(ATTACK_MEMBERS)}")
        for member in opts.members:
            if member not in ATTACK_MEMBERS:
                raise ConfigError(f"{name}.members: unknown member {member!r}; members: {list(ATTACK_MEMBERS)}")
        if len(set(opts.members)) != len(opts.members):
            raise ConfigError(f"{name}.members names a member twice: {list(opts.members)}")
        if list(opts.members) == ["transfer"]:
            raise ConfigError(f"{name}.members is only 'transfer', which re-scores what the other members found; "
                              f"add at least one of {list(ATTACK_MEMBERS[:-1])}")

    # -- what is maximised ------------------------------------------------------------------
    @property
    def penalised(self) -> bool:
        """Whether the objective (and so the reported cost) includes −λa‖δ/σ_H‖²."""
        return self.options.objective == "penalised"

    def _includes_penalty(self, ctx: "RunView") -> bool:
        return self.penalised or bool(ctx.exp.cfg.evaluation.include_perturbation_penalty)

    def objective_game(self, ctx: "RunView", forecaster: torch.nn.Module, adversary: Any = None) -> Any:
        """𝒥 of the run with ``adversary``, its λa set to 0 unless the reported cost includes
        the penalty: its total is then exactly the cost :meth:`score` reports."""
        game = ctx.exp.game_cost(forecaster, adversary)
        if not self._includes_penalty(ctx):
            game.lambda_a = 0.0
        return game

    def prepare(self, ctx: "RunView", cache: dict[str, Any]) -> Any:
        return prepared_split(ctx, cache, "test")

    # -- the members ------------------------------------------------------------------------
    def _own_members(self, ctx: "RunView", scheme: str, forecaster: torch.nn.Module, shared: Any
                   ) -> dict[str, torch.Tensor]:
        """Each member other than transfer, run on this scheme: member -> ``history_adv``."""
        exp, ac = ctx.exp, self.options
        out: dict[str, torch.Tensor] = {}
        for member in ac.members:
            if member in ATTACK_NORMS:
                adv = exp.inner_max(steps=ac.steps, restarts=ac.restarts, norm=member, step_size=ac.step_size,
                                    seed=seed_for(exp.cfg.seed, f"attack-{scheme}-{member}"))
            elif member == _SEARCH:
                adv = exp.per_sample_adversary(_SEARCH, queries=ac.queries,
                                               seed=seed_for(exp.cfg.seed, f"attack-{scheme}-{member}"))
            else:
                continue
            game = self.objective_game(ctx, forecaster, adv)
            out[member] = attack_histories([game], shared, exp.cfg.evaluation.batch_size)
        return out

    def prepare_schemes(self, ctx: "RunView", forecasters: dict[str, torch.nn.Module], shared: Any) -> None:
        """Attack every scheme with the gradient-based and gradient-free members (what the transfer
        member of each needs: the worst cases found against the others)."""
        if "transfer" not in self.options.members or len(forecasters) < 2:
            return
        for scheme, f in forecasters.items():
            found = self._own_members(ctx, scheme, f, shared)
            self._found[scheme] = found
            self._worst[scheme] = worst_case(self.objective_game(ctx, f), shared, found,
                                             ctx.exp.cfg.evaluation.batch_size)[0]

    def inputs(self, ctx: "RunView", scheme: str, forecaster: torch.nn.Module, shared: Any) -> Any:
        """The test set with ``history_adv`` from the strongest member of the ensemble on this scheme."""
        bs = ctx.exp.cfg.evaluation.batch_size
        game = self.objective_game(ctx, forecaster)
        found = self._found.pop(scheme, None)
        if found is None:
            found = self._own_members(ctx, scheme, forecaster, shared)
        candidates = {m: found[m] for m in self.options.members if m in found}
        others = {t: h for t, h in self._worst.items() if t != scheme}
        if "transfer" in self.options.members and others:
            candidates["transfer"] = worst_case(game, shared, others, bs)[0]
        history, _, winner, values = worst_case(game, shared, candidates, bs)
        names = list(candidates)
        self._wins[scheme] = {m: int((winner == i).sum()) for i, m in enumerate(names)}
        self._means[scheme] = {m: float(v.double().mean()) for m, v in values.items()}
        out = shared.clone(recurse=False)
        out.set(keys.HISTORY_ADV, history)
        return out

    def score(self, ctx: "RunView", forecaster: torch.nn.Module, inputs: Any) -> torch.Tensor:
        """The reported per-sample cost at the attack's histories: penalty-free, unless the
        objective is ``penalised`` (or ``evaluation.include_perturbation_penalty`` is set)."""
        kw = ctx.exp.cost_kwargs()
        kw["include_perturbation_penalty"] = self._includes_penalty(ctx)
        with torch.no_grad():
            return per_sample_costs(forecaster, ctx.exp.controller, inputs, **kw)["cost"]

    def report(self) -> dict[str, Any]:
        """The objective maximised, the members, and per scheme the samples each member won
        (its candidate was the worst case; a tie goes to the member listed first) and the mean
        cost each member alone reached."""
        what = ("the penalised payoff J_i (the -lambda_a |delta/sigma_H|^2 term included), which is also what "
                "is reported" if self.penalised else
                "the reported per-sample cost (penalty-free: regret + lambda_f |s_F - s_F_hat|^2)")
        return {"objective": self.options.objective, "members": list(self.options.members),
                "note": f"{self.label}: each member maximised {what}; every sample keeps its worst case over "
                        f"the members ({', '.join(self.options.members)}).",
                "wins": dict(self._wins), "member_mean": dict(self._means)}
