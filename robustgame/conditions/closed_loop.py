"""The closed-loop conditions: receding-horizon episodes on continued series (design §7).

``closed_loop`` and ``closed_loop_ood`` run each forecaster with the MPC at every step of the
test (OoD) series continued for K steps (:mod:`robustgame.envs`) and report the episode's cost
of tracking the true series minus that of a perfect forecaster: the closed-loop regret (with
bounds it can be slightly negative, since planning on the true future is not the best
closed-loop policy). Episode i continues test (OoD) example i.

``closed_loop_attack`` and ``closed_loop_attack_ood`` run the same episodes with an adversary in
the loop (design §7.3): at every replanning step k the window the forecaster observes is
perturbed, inside the threat model's box (each window δ_k on its own), and the forecaster and
MPC act on the perturbed window. Two adversaries (``closed_loop_attack.objective``):

* ``episode`` (default): the K perturbations δ_0..δ_{K−1} of an episode are chosen together to
  raise the episode's cost, by per-sample PGD through a differentiable copy of the loop
  (:func:`episode_costs`), the two constant box vertices δ_k = ±b·σ_H being candidates too;
* ``step``: greedy, at each step PGD on that step's plan cost alone (the reported cost of the
  forecast on the current window, penalty-free: J^C(û) − J^C(u) + λf‖s_F − ŝ_F‖² against the
  window's true future).

Either way the number reported is the environment's episode cost with those perturbations, less
the perfect forecaster's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import torch

from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from robustgame import keys
from robustgame.conditions.base import ConditionBase
from robustgame.errors import ConfigError
from robustgame.options import check_ranges
from robustgame.registry import register, spec
from robustgame.seeding import seed_for

if TYPE_CHECKING:
    from robustgame.context import RunView

__all__ = ["ClosedLoop", "ClosedLoopOoD", "ClosedLoopAttack", "ClosedLoopAttackOoD", "ClosedLoopAttackConfig",
           "closed_loop_steps", "step_attack", "episode_costs", "CLOSED_LOOP_OBJECTIVES", "MAX_STEPS"]

#: The most receding-horizon steps an episode may have: far beyond any horizon of ours, and short
#: of the hours a mistyped one (100000) would run for.
MAX_STEPS = 1000

#: What a closed-loop attack maximises: the episode's cost, or each step's plan cost (greedy).
CLOSED_LOOP_OBJECTIVES: tuple[str, ...] = ("episode", "step")


def closed_loop_steps(exp: Any) -> int:
    """K, the episode's receding-horizon steps: ``evaluation.closed_loop_steps``, else F."""
    k = exp.cfg.evaluation.closed_loop_steps
    return int(exp.data.info.horizon) if k is None else int(k)


@register("condition", "closed_loop")
class ClosedLoop(ConditionBase):
    """Closed-loop regret on the test series continued for K steps."""

    label = "Closed loop"
    #: the split whose series the episodes continue
    series_split: ClassVar[str] = "test"

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        k = cfg.evaluation.closed_loop_steps
        if k is not None and not 1 <= k <= MAX_STEPS:
            raise ConfigError(f"evaluation.closed_loop_steps must be between 1 and {MAX_STEPS} (each step of every "
                              f"episode is one MPC solve per test series; null: the horizon F), got {k}")
        if not hasattr(spec("dataset", cfg.dataset.name).factory, "long_split"):
            raise ConfigError(f"evaluation.conditions has {name!r}, but dataset {cfg.dataset.name!r} cannot continue "
                              f"its series for closed-loop episodes (it has no long_split method); remove the "
                              f"condition")

    def prepare(self, ctx: "RunView", cache: dict[str, Any]) -> Any:
        """The split's series continued for K steps, with the perfect forecaster's episode cost
        (the floor the regret is measured from) under ``floor``."""
        from robustgame.envs import TrueFuture, closed_loop_costs, long_series

        exp = ctx.exp
        K = closed_loop_steps(exp)
        series = long_series(exp.data.dataset, self.series_split, K)
        series.set("floor", closed_loop_costs(TrueFuture(), exp.controller, series, K))
        return series

    def score(self, ctx: "RunView", forecaster: torch.nn.Module, inputs: Any) -> torch.Tensor:
        from robustgame.envs import closed_loop_costs

        exp = ctx.exp
        with torch.no_grad():
            costs = closed_loop_costs(forecaster, exp.controller, inputs.exclude("floor"), closed_loop_steps(exp))
        return (costs - inputs.get("floor")).detach().to("cpu", torch.float64)


@register("condition", "closed_loop_ood")
class ClosedLoopOoD(ClosedLoop):
    """Closed-loop regret on the OoD series continued for K steps."""

    label = "Closed loop, OoD"
    series_split = "ood"




@dataclass
class ClosedLoopAttackConfig:
    """The closed-loop attack (the ``closed_loop_attack`` section, shared by its OoD twin).

    Attributes:
        objective: ``episode`` (default): PGD on the episode's cost over all K windows' perturbations
            together; ``step``: at each replanning step, PGD on that step's plan cost (module doc).
        steps: PGD steps (per episode, or per replanning step).
        restarts: random starts (per episode, or per replanning step).
        norm: ``sign`` (ℓ∞ steepest ascent) or ``l2`` steps.
        step_size: in units of σ_H (``None``: 2.5·bound/steps).
    """

    objective: str = "episode"
    steps: int = 20
    restarts: int = 1
    norm: str = "sign"
    step_size: float | None = None


def step_attack(exp: Any, forecaster: torch.nn.Module, adversary: torch.nn.Module) -> Any:
    """The greedy online adversary: 𝒥 of the run (its λf, scales, controller) with λa = 0 and
    ``adversary`` (a per-sample maximiser), so at each step it maximises the reported cost of the
    forecast on the current window (:func:`~robustgame.envs.mpc_policy` feeds it the window, the
    state and the window's true future)."""
    game = exp.game_cost(forecaster, adversary)
    game.lambda_a = 0.0
    return game


def _placement(module: Any) -> tuple[torch.dtype | None, torch.device | None]:
    from robustgame.envs.policy import _module_placement

    return _module_placement(module)


def _quad(v: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
    return ((v @ M) * v).sum(-1)


def episode_costs(forecaster: Any, controller: Any, series: torch.Tensor, x0: torch.Tensor,
                  windows: torch.Tensor) -> torch.Tensor:
    """The closed-loop episode cost ``[N]`` (float64) when step k's forecast is made from
    ``windows[:, k]`` ``[N, K, H, p]`` instead of the true window, differentiable in ``windows``.

    The loop of :class:`~robustgame.envs.tracking.SeriesTrackingEnv` written out: at step k the
    MPC plans on the forecast from x_k, the first control (saturated) is applied,
    x_{k+1} = A x_k + B u_k + E r_{k+1} with r_{k+1} = s_{H+k} (every channel tracked), and the
    stage cost (C x_{k+1} − r)ᵀQ(C x_{k+1} − r) + u_kᵀ R u_k is summed (Q_F at the last step).
    """
    pr = controller.problem
    d = torch.float64
    A, Bm, C, E = (getattr(pr, n).to(d) for n in ("A", "B", "C", "E"))
    Q, Qf, R = (getattr(pr, n).to(d) for n in ("Q", "Qf", "R"))
    u_min, u_max = pr.u_min.to(d), pr.u_max.to(d)
    f_dtype, f_dev = _placement(forecaster)
    c_dtype, c_dev = _placement(controller)
    N, K, H, _ = windows.shape
    x = x0.to(d)
    cost = x.new_zeros(N)
    for k in range(K):
        w = windows[:, k]
        td = TensorDict({forecaster.in_keys[0]: w.to(dtype=f_dtype or w.dtype, device=f_dev or w.device)},
                        batch_size=[N])
        fc = forecaster(td).get(forecaster.out_keys[0])
        _, u = controller.solve(x.to(dtype=c_dtype or d, device=c_dev or x.device),
                                fc.to(dtype=c_dtype or d, device=c_dev or x.device))
        u0 = torch.maximum(torch.minimum(u[:, 0].to(d).to(x.device), u_max), u_min)
        r = series[:, H + k].to(d)
        x = x @ A.T + u0 @ Bm.T + r @ E.T
        err = x @ C.T - r
        cost = cost + (_quad(err, Qf) if k == K - 1 else _quad(err, Q)) + _quad(u0, R)
    return cost


class _Replay(TensorDictModuleBase):
    """The closed-loop adversary that feeds step k of episode i the window ``windows[i, k]``."""

    def __init__(self, windows: torch.Tensor) -> None:
        from robustgame.envs.tracking import EPISODE, STEP

        super().__init__()
        self.windows = windows
        self.in_keys, self.out_keys = [keys.HISTORY, STEP, EPISODE], [keys.HISTORY_ADV]

    def forward(self, td):
        from robustgame.envs.tracking import EPISODE, STEP

        k, i = td.get(STEP)[:, 0].long(), td.get(EPISODE).long()
        td.set(keys.HISTORY_ADV, self.windows[i, k].to(td.get(keys.HISTORY)))
        return td


@dataclass
class _Episodes:
    """A scheme's inputs of a closed-loop attack: the shared series and the scheme (its seed)."""

    series: Any
    scheme: str


@register("condition", "closed_loop_attack")
class ClosedLoopAttack(ClosedLoop):
    """Closed-loop regret on the test series continued for K steps, with the observed window
    attacked at every replanning step (module doc)."""

    label = "Closed loop, attacked"
    needs_bound = True
    section = "closed_loop_attack"
    options_class = ClosedLoopAttackConfig

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        super().check_config(cfg, name)
        opts = cfg.section(cls.section or name)
        check_ranges(cls.section, opts, positive=("steps", "restarts"), positive_or_none=("step_size",))
        if opts.norm not in ("sign", "l2"):
            raise ConfigError(f"{cls.section}.norm must be 'sign' or 'l2', got {opts.norm!r}")
        if opts.objective not in CLOSED_LOOP_OBJECTIVES:
            raise ConfigError(f"{cls.section}.objective must be one of {list(CLOSED_LOOP_OBJECTIVES)}, got "
                              f"{opts.objective!r}")

    def inputs(self, ctx: "RunView", scheme: str, forecaster: torch.nn.Module, shared: Any) -> Any:
        return _Episodes(shared, scheme)

    def _seed(self, ctx: "RunView", scheme: str) -> int:
        return seed_for(ctx.exp.cfg.seed, f"closed-loop-attack-{self.series_split}-{scheme}")

    def windows(self, ctx: "RunView", forecaster: torch.nn.Module, series: Any, scheme: str) -> torch.Tensor:
        """The episode objective's perturbed windows ``[N, K, H, p]``: per episode, the worst of
        PGD over all K windows' perturbations and the two constant box vertices (by
        :func:`episode_costs`)."""
        exp, o = ctx.exp, self.options
        K = closed_loop_steps(exp)
        s, x0 = series.get("series").to(torch.float64), series.get("x0").to(torch.float64)
        N, T, p = s.shape
        H = T - int(exp.controller.horizon) - K
        clean = torch.stack([s[:, k:k + H] for k in range(K)], 1)  # [N, K, H, p]
        adv = exp.per_sample_adversary("pgd", history_len=K * H, steps=o.steps, restarts=o.restarts, norm=o.norm,
                                       step_size=o.step_size, seed=self._seed(ctx, scheme)).double()
        copies: dict[int, tuple[torch.Tensor, torch.Tensor]] = {1: (s, x0)}

        def cost_fn(stacked: torch.Tensor) -> torch.Tensor:  # [R·N, K·H, p] -> [R·N]
            reps = stacked.shape[0] // N
            if reps not in copies:
                copies[reps] = (s.repeat(reps, 1, 1), x0.repeat(reps, 1))
            ss, xx = copies[reps]
            return episode_costs(forecaster, exp.controller, ss, xx, stacked.reshape(-1, K, H, p))

        flat = clean.reshape(N, K * H, p)
        td = TensorDict({keys.HISTORY: flat}, batch_size=[N])
        found = adv.maximize(cost_fn, td, stacked=True)
        ones = flat.new_ones(N, K * H, int(adv.num_attacked))
        candidates = [found, adv.compose(flat, ones * adv.box(flat)), adv.compose(flat, -ones * adv.box(flat))]
        with torch.no_grad():
            values = [cost_fn(c) for c in candidates]
        best, best_v = candidates[0], values[0]
        for c, v in zip(candidates[1:], values[1:]):
            better = v > best_v
            best = torch.where(better.reshape(-1, 1, 1), c, best)
            best_v = torch.where(better, v, best_v)
        return best.reshape(N, K, H, p).detach()

    def score(self, ctx: "RunView", forecaster: torch.nn.Module, inputs: Any) -> torch.Tensor:
        from robustgame.envs import closed_loop_costs

        exp, o = ctx.exp, self.options
        series = inputs.series.exclude("floor")
        K = closed_loop_steps(exp)
        if o.objective == "step":
            attacker = step_attack(exp, forecaster, exp.inner_max(
                steps=o.steps, restarts=o.restarts, norm=o.norm, step_size=o.step_size,
                seed=self._seed(ctx, inputs.scheme)))
            costs = closed_loop_costs(forecaster, exp.controller, series, K, adversary=attacker)
        else:
            windows = self.windows(ctx, forecaster, series, inputs.scheme)
            costs = closed_loop_costs(forecaster, exp.controller, series, K, adversary=_Replay(windows),
                                      batch_size=max(1, series.batch_size[0]))
        return (costs - inputs.series.get("floor")).detach().to("cpu", torch.float64)


@register("condition", "closed_loop_attack_ood")
class ClosedLoopAttackOoD(ClosedLoopAttack):
    """Closed-loop regret on the OoD series continued for K steps, attacked at every step."""

    label = "Closed loop, OoD, attacked"
    series_split = "ood"
