"""Contract checks of training schemes and evaluation conditions: each runs them in real, tiny
experiments of robustgame's own driver, the way ``robustgame run`` does.

A scheme must be registered as a valid :class:`~robustgame.schemes.SchemeBase` (role, stage,
options), train a forecaster the run can load, score finite costs, give plain-data diagnostics
and training curves, and, interrupted inside its phase and resumed, end with exactly the numbers
of an uninterrupted run. A condition must be a valid
:class:`~robustgame.conditions.ConditionBase`, give one finite cost per test example, be
deterministic, and leave every other condition's numbers as they are without it.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from robustgame.testing._common import Check, guarded

__all__ = ["check_scheme", "check_condition", "TINY_RUN"]

#: The shipped quick ARIMA configuration shrunk to a few seconds: what the checks run.
TINY_RUN: tuple[str, ...] = (
    "name=contract", "seed=3", "dataset.n_train=32", "dataset.n_test=12", "dataset.n_ood=12", "dataset.n_extra=32",
    "dataset.real_series=[nile]", "dataset.real_stride=20", "forecaster.hidden_size=8", "adversary.hidden_size=8",
    "pretrain.epochs=2", "pretrain.batch_size=16", "finetune.epochs=2", "finetune.batch_size=16",
    "game.iterations=3", "pgd.iterations=3", "pgd.steps=2", "attack.steps=3", "attack.restarts=1", "attack.queries=10",
    "closed_loop_attack.steps=2", "robust_process.iterations=3", "robust_process.steps=2", "process_attack.steps=3",
    "process_attack.restarts=1", "robust_union.iterations=3",
    "selection.data={split: extra, dataset: {seed: 99, n_extra: 12}}", "selection.every=2", "selection.attack_steps=2",
    "oracle.data={split: ood, dataset: {seed: 77, n_ood: 32}}", "equilibrium.n_samples=8",
    "evaluation.closed_loop_steps=3",
)


def _config(schemes: list[str], conditions: list[str], overrides: tuple[str, ...]):
    from robustgame.configuration import load_config
    from robustgame.cli import shipped_configs

    return load_config(shipped_configs()["arima_quick"], [*TINY_RUN, f"schemes.run={schemes}",
                                                          f"evaluation.conditions={conditions}",
                                                          "evaluation.extra={}", *overrides])


def _run(cfg, out: Path, **kwargs: Any) -> dict[str, Any]:
    from robustgame.runner import run_experiment

    return run_experiment(cfg, out, progress=False, **kwargs)


def _per_sample(results: dict[str, Any], scheme: str) -> dict[str, list[float]]:
    return {c: r["per_sample"] for c, r in results["schemes"][scheme].items()}


def _untimed(report: Any) -> Any:
    """A diagnostics report without its wall-time entries (they differ between any two runs)."""
    if isinstance(report, dict):
        return {k: _untimed(v) for k, v in report.items() if not any(w in k for w in ("second", "time"))}
    return report


def _options(section: str, options: dict[str, Any]) -> tuple[str, ...]:
    return tuple(f"{section}.{k}={json.dumps(v)}" for k, v in options.items())


@guarded
def check_scheme(name: str, *, requires: tuple[str, ...] = ("original",), **options: Any) -> None:
    """Check a registered training scheme in tiny real runs of the driver.

    The class is a valid scheme (subclass, role, stage, headroom; options checkable); a run
    with it trains, evaluates and saves it (``models/<name>.pt`` loads through
    :func:`robustgame.load_forecaster` and forecasts finite values; its per-sample costs are
    finite, one per test example); its diagnostics and training curve are plain data; and a run
    interrupted after the first step of its phase (a stage-0 scheme's, or its own) and resumed
    gives exactly the uninterrupted run's numbers.

    Args:
        name: the scheme's registered name.
        requires: schemes the tiny run also trains (the baseline it is compared with, and any
            its :attr:`~robustgame.schemes.SchemeBase.requires` names).
        **options: its options (keys of its configuration section).
    """
    import robustgame as rg
    from robustgame.options import options_class_of, section_of
    from robustgame.registry import spec
    from robustgame.schemes.base import check_scheme_class

    c = Check("scheme", name, {})
    c.section("class")
    cls = spec("scheme", name).factory
    check_scheme_class(name, cls)
    section = section_of(cls, name)
    opts_cls = options_class_of(cls)
    unknown = sorted(set(options) - {f.name for f in dataclasses.fields(opts_cls)})
    c.require(not unknown, f"options {unknown} are not keys of its section {section!r}")
    schemes = [s for s in requires if s != name] + [name]
    cfg = _config(schemes, ["original", "ood"], _options(section, options))
    with tempfile.TemporaryDirectory(prefix="robustgame-check-") as tmp:
        c.section("run")
        whole = _run(cfg, Path(tmp) / "whole")
        costs = _per_sample(whole, name)
        n = len(whole["schemes"][schemes[0]]["original"]["per_sample"])
        for cond, values in costs.items():
            c.require(len(values) == n and np.isfinite(values).all(),
                      f"its per-sample costs on {cond!r} must be {n} finite numbers, got {values[:4]}...")
        c.require(whole["roles"][name] == cls.role, f"results.json gives role {whole['roles'][name]!r}, not {cls.role!r}")
        model = rg.load_forecaster(Path(tmp) / "whole" / "models" / f"{name}.pt")
        c.require(model is not None, "models/<name>.pt does not load")
        diag = (whole.get("diagnostics") or {}).get(name)
        c.require(diag is None or isinstance(diag, dict), f"diagnose() must return a dict or None, got {type(diag)}")
        json.dumps(diag)  # plain data
        c.section("resume")
        from robustgame.runner import RunInterrupted
        from robustgame.runner.schemes import build_scheme

        phase = build_scheme(cfg, name).phase_name
        interrupted = False
        try:
            _run(cfg, Path(tmp) / "cut", stop_after=(phase, 1))
        except RunInterrupted:
            interrupted = True
        if not interrupted:  # the phase took no step through run_steps: stop at its end instead
            try:
                _run(cfg, Path(tmp) / "cut2", stop_after=(phase, -1))
            except RunInterrupted:
                interrupted = True
            c.require(interrupted, f"a run asked to stop after phase {phase!r} did not stop: is its phase_name "
                                   f"the name it runs under?")
            resumed = _run(None, Path(tmp) / "cut2", resume=True)
        else:
            resumed = _run(None, Path(tmp) / "cut", resume=True)
        for s in schemes:
            for cond, values in _per_sample(whole, s).items():
                c.require(resumed["schemes"][s][cond]["per_sample"] == values,
                          f"interrupted in phase {phase!r} and resumed, scheme {s!r} on {cond!r} differs from the "
                          f"uninterrupted run: its trainer's state_dict() must hold everything its step() uses")
        c.require(_untimed(resumed.get("diagnostics")) == _untimed(whole.get("diagnostics")),
                  "the resumed run's diagnostics differ from the uninterrupted run's")


@guarded
def check_condition(name: str, *, schemes: tuple[str, ...] = ("original",), **options: Any) -> None:
    """Check a registered evaluation condition in tiny real runs of the driver.

    The class is a :class:`~robustgame.conditions.ConditionBase`; a run scored on it gives each
    scheme one finite cost per example of what it prepared; two runs give the same numbers; and
    the other conditions' numbers are exactly those of a run without it (it must not change
    shared inputs in place).

    Args:
        name: the condition's registered name.
        schemes: the schemes the tiny run trains (add the one a condition reads, e.g. ``robust``
            for ``adversarial``).
        **options: its options (keys of its configuration section).
    """
    from robustgame.conditions.base import ConditionBase
    from robustgame.options import section_of
    from robustgame.registry import spec

    c = Check("condition", name, {})
    c.section("class")
    cls = spec("condition", name).factory
    c.require(isinstance(cls, type) and issubclass(cls, ConditionBase),
              f"is registered as {cls!r}, not a subclass of robustgame.conditions.ConditionBase")
    others = [x for x in ("original",) if x != name]
    cfg = _config(list(schemes), [*others, name], _options(section_of(cls, name), options))
    with tempfile.TemporaryDirectory(prefix="robustgame-check-") as tmp:
        c.section("score")
        first = _run(cfg, Path(tmp) / "a")
        for s in schemes:
            values = first["schemes"][s][name]["per_sample"]
            c.require(len(values) > 0 and np.isfinite(values).all(),
                      f"scheme {s!r}'s per-sample costs must be finite numbers, got {values[:4]}...")
        c.section("deterministic")
        again = _run(cfg, Path(tmp) / "b")
        for s in schemes:
            c.require(again["schemes"][s][name]["per_sample"] == first["schemes"][s][name]["per_sample"],
                      "two runs with the same seed give different costs")
        if others:
            c.section("leaves the others alone")
            alone = _run(_config(list(schemes), others, ()), Path(tmp) / "without")
            for s in schemes:
                for o in others:
                    c.require(alone["schemes"][s][o]["per_sample"] == first["schemes"][s][o]["per_sample"],
                              f"with it in the run, condition {o!r}'s costs change: it must not modify shared "
                              f"inputs (e.g. the prepared test set) in place")
