"""The closed-loop conditions: receding-horizon episodes on continued series (design §7).

``closed_loop`` and ``closed_loop_ood`` run each forecaster with the MPC at every step of the
test (OoD) series continued for K steps (:mod:`robustgame.envs`) and report the episode's cost
of tracking the true series minus that of a perfect forecaster: the closed-loop regret (with
bounds it can be slightly negative, since planning on the true future is not the best
closed-loop policy). Episode i continues test (OoD) example i.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import torch

from robustgame.conditions.base import ConditionBase
from robustgame.errors import ConfigError
from robustgame.registry import register, spec

if TYPE_CHECKING:
    from robustgame.context import RunView

__all__ = ["ClosedLoop", "ClosedLoopOoD", "closed_loop_steps", "MAX_STEPS"]

#: The most receding-horizon steps an episode may have: far beyond any horizon of ours, and short
#: of the hours a mistyped one (100000) would run for.
MAX_STEPS = 1000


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
