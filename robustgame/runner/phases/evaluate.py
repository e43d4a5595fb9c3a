"""``evaluate``: the per-sample cost of every scheme on every condition.

The conditions are registered objects (:mod:`robustgame.conditions`): each prepares what every
scheme shares once, then gives each scheme's frozen forecaster its inputs and scores it. This
phase only loops, in the configuration's order, and keeps the numbers.
"""

from __future__ import annotations

from typing import Any

import torch

from robustgame.conditions.base import ConditionBase
from robustgame.runner.context import RunContext, log
from robustgame.runner.progress import progress_bar

__all__ = ["Evaluate", "condition_names", "build_conditions"]


def condition_names(cfg) -> list[str]:
    """The run's conditions in report order: ``evaluation.conditions``, then the extra sets."""
    return list(cfg.evaluation.conditions) + list(cfg.evaluation.extra)


def build_conditions(cfg) -> dict[str, ConditionBase]:
    """Every condition of the run, made with its options, by name in report order."""
    from robustgame.conditions.clean import ExtraSet
    from robustgame.options import build_configured, section_of
    from robustgame.registry import spec
    from robustgame.runner.schemes import options_for

    out: dict[str, ConditionBase] = {}
    for name in cfg.evaluation.conditions:
        cls = spec("condition", name).factory
        out[name] = build_configured(cls, name, options_for(cfg, section_of(cls, name)))
    for name, ref in cfg.evaluation.extra.items():
        out[name] = ExtraSet(name, ref)
    return out


class Evaluate:
    """Per-sample costs ``state["evaluation"][scheme][condition]`` (lists of floats), the
    perturbed histories each scheme was scored on (``state["attacked_histories"]``), and what
    each condition reports about itself (``state["condition_reports"]``)."""

    name = "evaluate"

    def run(self, ctx: RunContext) -> None:
        cfg = ctx.cfg
        with ctx.timed(self.name):
            ctx.seed_phase(self.name)
            conditions = build_conditions(cfg)
            cache: dict[str, Any] = {}
            shared = {c: cond.prepare(ctx, cache) for c, cond in conditions.items()}
            forecasters = {s: ctx.exp.forecaster(ctx.models[s], eval_mode=True) for s in cfg.schemes.run}
            for c, cond in conditions.items():  # what needs every scheme's forecaster at once
                cond.prepare_schemes(ctx, dict(forecasters), shared[c])
            out: dict[str, dict[str, list[float]]] = {}
            attacked: dict[str, dict[str, torch.Tensor]] = {}  # for load_run
            for scheme in progress_bar(cfg.schemes.run, desc="evaluate", disable=not ctx.progress, leave=False):
                # built again, as before prepare_schemes existed: building seeds torch's global
                # generator, so every scheme's scoring starts from the same state as it always did
                f = ctx.exp.forecaster(ctx.models[scheme], eval_mode=True)
                out[scheme], attacked[scheme] = {}, {}
                inputs = {c: cond.inputs(ctx, scheme, f, shared[c]) for c, cond in conditions.items()}
                for c, cond in conditions.items():
                    perturbed = cond.perturbed(inputs[c])
                    if perturbed is not None:
                        attacked[scheme][c] = perturbed
                    cost = cond.score(ctx, f, inputs[c])
                    out[scheme][c] = [float(v) for v in cost.tolist()]
                    log.info("[evaluate] %s on %s: mean %.6g", scheme, c, float(cost.mean()))
            ctx.state["evaluation"] = out
            ctx.state["attacked_histories"] = attacked
            reports = {c: cond.report() for c, cond in conditions.items()}
            ctx.state["condition_reports"] = {c: r for c, r in reports.items() if r is not None}
