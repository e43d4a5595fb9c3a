"""The report of a finished run: ``results.json``, ``table.md``, the figures, and one
self-describing file per trained forecaster in ``models/``."""

from __future__ import annotations

from typing import Any

import torch

from robustgame import keys
from robustgame.atomic_io import atomic_path
from robustgame.conditions.base import ORIGINAL_SPLIT, first_shifted
from robustgame.results import figures as plots, report, stats
from robustgame.scoring import per_sample_costs, prepare_condition
from robustgame.runner.build import Experiment, forecaster_spec
from robustgame.seeding import seed_for
from robustgame.runner.environment import environment_info
from robustgame.runner.phases.evaluate import build_conditions, condition_names
from robustgame.runner.schemes import build_schemes
from robustgame.schemes.base import REFERENCE
from robustgame.runner.rundir import RunDir

__all__ = ["write_report", "forecaster_file"]

#: The ``format`` entry of a self-describing forecaster file.
FORECASTER_FORMAT = "robustgame.forecaster/1"


def forecaster_file(exp: Experiment, state_dict: dict, scheme: str) -> dict[str, Any]:
    """What ``models/<scheme>.pt`` holds: the forecaster's registered name, its constructor
    arguments (plain data), dtype and weights, so that it loads with ``weights_only=True``
    and no configuration (:func:`robustgame.load_forecaster`)."""
    return {"format": FORECASTER_FORMAT, "scheme": scheme, **forecaster_spec(exp.cfg, exp.data),
            "state_dict": state_dict}


def _selection(state: dict, phases: dict[str, str]) -> dict[str, Any]:
    """Each scheme's validation-selection record, logged under its phase's name."""
    logs = state["logs"]
    return {s: logs[f"{p}_selection"] for s, p in phases.items() if logs.get(f"{p}_selection")}


def write_report(rd: RunDir, exp: Experiment, state: dict[str, Any]) -> dict[str, Any]:
    """Write every output of a finished run into ``rd`` and return ``results.json``'s contents."""
    cfg = exp.cfg
    ev = state["evaluation"]
    method = cfg.evaluation.ci
    kw = {"n_resamples": cfg.evaluation.bootstrap_samples, "seed": cfg.seed} if method in ("bootstrap", "bca") else {}
    conds = condition_names(cfg)
    schemes = {s: {c: stats.summarize(ev[s][c], method, **kw) for c in conds} for s in cfg.schemes.run}
    timing = {k: float(v) for k, v in state["timing"].items()}
    timing["total"] = float(sum(timing.values()))
    built = {s.name: s for s in build_schemes(cfg)}
    built = {s: built[s] for s in cfg.schemes.run}  # table order: schemes.run's
    roles = {s: b.role for s, b in built.items()}
    ends = tuple(next((s for s, b in built.items() if b.headroom == end), None) for end in ("floor", "ceiling"))
    styles = plots.scheme_styles(built)
    labels = {"schemes": {s: styles[s][0] for s in built},
              "conditions": {c: cond.label or c for c, cond in build_conditions(cfg).items()}}
    extra = {"selection": _selection(state, {s: b.phase_name for s, b in built.items()}),
             "environment": environment_info(), "labels": labels,
             "condition_reports": dict(state.get("condition_reports") or {})}
    results = report.build_results(cfg.to_dict(), schemes, dict(state["diagnostics"] or {}), timing,
                                   cfg.evaluation.alternative, roles, ends,
                                   n_resamples=cfg.evaluation.bootstrap_samples, seed=cfg.seed, **extra)
    for s in cfg.schemes.run:
        _save_model(rd, s, forecaster_file(exp, state["models"][s], s))
    rd.write_json(rd.RESULTS, results)
    rd.write_text(rd.TABLE, report.format_table(results))
    shown = cfg.evaluation.figure_conditions  # None: every condition
    plots.plot_costs(schemes, rd / "costs.png", title=cfg.name, conditions=shown)
    plots.plot_differences(schemes, roles, rd / "differences.png", title=cfg.name, conditions=shown)
    _plot_trajectories(rd, exp, state, [s for s, b in built.items() if b.role != REFERENCE])
    curves = {s: c for s, b in built.items() if (c := b.training_curve(state["logs"])) is not None}
    plots.plot_training(curves, state["logs"].get("pretrain", {}).get("loss", []), rd / "training.png")
    return results


def _save_model(rd: RunDir, scheme: str, obj: dict) -> None:
    """``models/<scheme>.pt``, written to a temporary name and renamed (never half-written)."""
    path = rd.model_path(scheme)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def _plot_trajectories(rd: RunDir, exp: Experiment, state: dict, shown: list[str]) -> None:
    """Forecasts of the ``shown`` schemes (the reference ones would crowd the figure) on a few
    examples of the first shifted split a condition of the run reads (``ood`` in the shipped
    configurations; :func:`~robustgame.conditions.base.first_shifted`), else the original test split."""
    cfg, data = exp.cfg, exp.data
    shifted = first_shifted(cfg.evaluation.conditions, cfg)
    which = shifted[1] if shifted is not None and shifted[1] in data.splits else ORIGINAL_SPLIT
    base = data.splits[which]
    K = min(cfg.evaluation.n_trajectories, base.batch_size[0])
    g = torch.Generator().manual_seed(seed_for(cfg.seed, "trajectory-examples"))
    idx = torch.randperm(base.batch_size[0], generator=g)[:K].to(base.device)
    td = base[idx]
    future = td.get(keys.FUTURE)
    prepared = prepare_condition(td, exp.controller, batch_size=cfg.evaluation.batch_size)
    fc, costs = {}, {}
    with torch.no_grad():
        for s in shown:
            f = exp.forecaster(state["models"][s], eval_mode=True)
            pred = f(td.select(*f.in_keys).clone(recurse=False)).get(f.out_keys[0])
            fc[s] = pred.detach().cpu().double().numpy()
            # the table's quantity on these clean examples (regret + λf‖s_F − ŝ_F‖², the run's scales), not J^C(û)
            costs[s] = per_sample_costs(f, exp.controller, prepared, **exp.cost_kwargs())["cost"].numpy()
    names = list(getattr(data.info, "channel_names", []) or [])
    where = plots.condition_label(shifted[0]) if which != ORIGINAL_SPLIT else which
    plots.plot_trajectories(td.get(keys.HISTORY).cpu().double().numpy(), future.cpu().double().numpy(), fc, costs,
                            rd / "trajectories.png", names, title=f"{cfg.name}: {where} examples",
                            cost_label="overall cost")
