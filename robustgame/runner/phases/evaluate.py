"""``evaluate``: the per-sample cost of every scheme on every test condition.

Conditions (SPEC §4, §6): ``original``, ``ood``, ``real`` and each ``evaluation.extra`` set are
clean; ``adversarial`` is the final adversary of the ``robust`` game applied to the original
test set (the same histories for every scheme); ``attack`` is a fresh per-sample attack on each
scheme's own frozen forecaster, on the original test set, under the run's threat model.
``closed_loop`` and ``closed_loop_ood`` run each forecaster with the MPC receding-horizon on the
test (OoD) series continued for K steps (:mod:`robustgame.envs`) and report the episode's cost of
tracking the true series minus that of a perfect forecaster (the closed-loop regret).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.runner.build import Experiment
from robustgame.seeding import seed_for
from robustgame.scoring import attack_histories, per_sample_costs, prepare_condition
from robustgame.runner.context import RunContext, log
from robustgame.schemes.game_training import cost_kwargs
from robustgame.runner.progress import progress_bar

__all__ = ["Evaluate", "condition_names", "condition_inputs", "CLOSED_LOOP"]

#: Closed-loop conditions -> the split whose series they continue.
CLOSED_LOOP = {"closed_loop": "test", "closed_loop_ood": "ood"}


def condition_names(cfg) -> list[str]:
    """The run's conditions in report order: the configured built-in ones, then the extra sets."""
    return list(cfg.evaluation.conditions) + list(cfg.evaluation.extra)


def shared_conditions(exp: Experiment, adversary=None) -> dict[str, TensorDict]:
    """Every condition whose inputs do not depend on the scheme, prepared (truth's plan cost
    cached; ``history_adv`` from ``adversary``, the robust game's final one, for
    ``adversarial``). ``attack`` maps to the clean original test set it starts from."""
    cfg, data, bs = exp.cfg, exp.data, exp.cfg.evaluation.batch_size
    sets: dict[str, TensorDict] = {}
    test: list[TensorDict] = []  # the original test set, prepared once for every condition built on it

    def prepared_test() -> TensorDict:
        if not test:
            test.append(prepare_condition(data.splits["test"], exp.controller, None, bs))
        return test[0]

    for cond in cfg.evaluation.conditions:
        if cond in CLOSED_LOOP:
            sets[cond] = _closed_loop_series(exp, CLOSED_LOOP[cond])
        elif cond in ("original", "attack"):
            sets[cond] = prepared_test()
        elif cond == "ood":
            sets[cond] = prepare_condition(data.splits["ood"], exp.controller, None, bs)
        elif cond == "real":
            sets[cond] = prepare_condition(data.real, exp.controller, None, bs)
        elif cond == "adversarial":  # the truth's plan cost is the clean test set's
            sets[cond] = prepare_condition(prepared_test(), exp.controller, adversary, bs)
    for name, ref in cfg.evaluation.extra.items():
        sets[name] = prepare_condition(exp.data_ref(ref, f"evaluation.extra.{name}"), exp.controller, None, bs)
    return sets


def _closed_loop_series(exp: Experiment, split: str) -> TensorDict:
    """The split's series continued for K closed-loop steps, with the perfect forecaster's
    episode cost (the floor the reported regret is measured from)."""
    from robustgame.envs import TrueFuture, closed_loop_costs, long_series

    K = closed_loop_steps(exp)
    series = long_series(exp.data.dataset, split, K)
    series.set("floor", closed_loop_costs(TrueFuture(), exp.controller, series, K))
    return series


def closed_loop_steps(exp: Experiment) -> int:
    k = exp.cfg.evaluation.closed_loop_steps
    return int(exp.data.info.horizon) if k is None else int(k)


def closed_loop_regret(exp: Experiment, forecaster, series: TensorDict) -> torch.Tensor:
    """Per-episode closed-loop cost ``[N]`` of ``forecaster`` minus the perfect forecaster's."""
    from robustgame.envs import closed_loop_costs

    costs = closed_loop_costs(forecaster, exp.controller, series.exclude("floor"), closed_loop_steps(exp))
    return costs - series.get("floor")


def attacked_condition(exp: Experiment, forecaster, test: TensorDict, scheme: str) -> TensorDict:
    """The ``attack`` condition for one scheme: the test set with ``history_adv`` from the
    strongest of an ensemble of fresh per-sample attacks (every norm of ``attack.norms``,
    ``attack.restarts`` random starts each) on this scheme's frozen forecaster."""
    ac = exp.cfg.attack
    games = [exp.game_cost(forecaster, exp.inner_max(steps=ac.steps, restarts=ac.restarts, norm=norm,
                                                     step_size=ac.step_size,
                                                     seed=seed_for(exp.cfg.seed, f"attack-{scheme}-{norm}")))
             for norm in ac.norms]
    out = test.clone(recurse=False)
    out.set(keys.HISTORY_ADV, attack_histories(games, test, exp.cfg.evaluation.batch_size))
    return out


def condition_inputs(exp: Experiment, scheme: str, forecaster, shared: dict[str, TensorDict]
                     ) -> dict[str, TensorDict]:
    """Every condition's input for ``scheme``: the shared ones, and its own ``attack``."""
    return {cond: attacked_condition(exp, forecaster, shared[cond], scheme) if cond == "attack" else shared[cond]
            for cond in condition_names(exp.cfg)}


class Evaluate:
    """Per-sample costs ``state["evaluation"][scheme][condition]`` (lists of floats)."""

    name = "evaluate"

    def run(self, ctx: RunContext) -> None:
        exp, cfg = ctx.exp, ctx.cfg
        with ctx.timed(self.name):
            ctx.seed_phase(self.name)
            adversary = (exp.adversary(ctx.state["models"]["adversary"], eval_mode=True)
                         if "adversarial" in cfg.evaluation.conditions else None)
            shared = shared_conditions(exp, adversary)
            kw = cost_kwargs(exp)
            out: dict[str, dict[str, list[float]]] = {}
            attacked: dict[str, dict[str, torch.Tensor]] = {}  # the perturbed histories, for load_run
            for scheme in progress_bar(cfg.schemes.run, desc="evaluate", disable=not ctx.progress, leave=False):
                f = exp.forecaster(ctx.state["models"][scheme], eval_mode=True)
                out[scheme], attacked[scheme] = {}, {}
                for cond, td in condition_inputs(exp, scheme, f, shared).items():
                    if cond in CLOSED_LOOP:
                        with torch.no_grad():
                            out[scheme][cond] = [float(v) for v in closed_loop_regret(exp, f, td).tolist()]
                        continue
                    if keys.HISTORY_ADV in td.keys():
                        attacked[scheme][cond] = td.get(keys.HISTORY_ADV).detach().cpu()
                    with torch.no_grad():  # scoring only: no autograd graph through the controller
                        res = per_sample_costs(f, exp.controller, td, **kw)
                    out[scheme][cond] = [float(v) for v in res["cost"].tolist()]
                    log.info("[evaluate] %s on %s: mean %.6g", scheme, cond, float(res["cost"].mean()))
            ctx.state["evaluation"] = out
            ctx.state["attacked_histories"] = attacked
