"""A training scheme of the user's own, registered as a plugin, trained, evaluated and compared
by the runner like the built-in ones; and the configuration errors a scheme can give."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import robustgame as rg
from robustgame.errors import ConfigError
from robustgame.registry import REGISTRY
from robustgame.runner import run_experiment
from robustgame.schemes import SchemeBase

NAME = "test_copy_of"


class CopyOf(SchemeBase):
    """A 'robust' scheme that trains nothing: its forecaster is the named scheme's, with every
    weight scaled by ``scale``. With ``scale = 1`` its costs are that scheme's, sample for sample."""

    role = "robust"
    label = "Copy"

    def __init__(self, source: str = "original", scale: float = 1.0) -> None:
        super().__init__()
        self.source, self.scale = source, scale

    def run(self, ctx) -> None:
        f = ctx.exp.forecaster(ctx.state["models"][self.source])
        with torch.no_grad():
            for p in f.parameters():  # the weights, not buffers such as the normaliser's statistics
                p.mul_(self.scale)
        ctx.state["models"][self.name] = f.state_dict()


@pytest.fixture(scope="module")
def registered():
    rg.register("scheme", NAME)(CopyOf)
    try:
        yield
    finally:
        REGISTRY.unregister("scheme", NAME)


@pytest.fixture(scope="module")
def finished(registered, tmp_path_factory, tiny):
    # the plugin listed first: it still runs after Original, whose weights it copies (stage 1)
    cfg = tiny(f"schemes.run=[{NAME}, original, random]", "evaluation.conditions=[original, ood]",
               "evaluation.extra={}", "equilibrium.enabled=false")
    out = tmp_path_factory.mktemp("plugin") / "run"
    return out, run_experiment(cfg, out, progress=False)


def test_a_plugin_scheme_is_trained_evaluated_and_compared_like_a_built_in_one(finished):
    out, res = finished
    s = res["schemes"]
    assert res["roles"] == {NAME: "robust", "original": "baseline", "random": "baseline"}
    for cond in ("original", "ood"):
        # the same weights give the same costs, sample for sample: 0 % improvement on Original,
        # and on Random what Original itself would show against Random
        assert s[NAME][cond]["per_sample"] == s["original"][cond]["per_sample"]
        assert res["comparisons"][NAME]["original"][cond]["improvement_pct"] == 0.0
        orig, rand = np.array(s["original"][cond]["per_sample"]), np.array(s["random"][cond]["per_sample"])
        assert res["comparisons"][NAME]["random"][cond]["improvement_pct"] == pytest.approx(
            100 * (rand.mean() - orig.mean()) / abs(rand.mean()))
    assert res["improvement_pct"] == {b: {c: v["improvement_pct"] for c, v in row.items()}
                                      for b, row in res["comparisons"][NAME].items()}
    saved = torch.load(out / "models" / f"{NAME}.pt", weights_only=True)["state_dict"]
    original = torch.load(out / "models" / "original.pt", weights_only=True)["state_dict"]
    assert saved.keys() == original.keys() and all(torch.equal(saved[k], original[k]) for k in saved)
    assert "| **Copy** |" in (out / "table.md").read_text()  # its registered label, bold as a robust scheme
    assert json.loads((out / "results.json").read_text()) == res


def test_scheme_options_reach_the_scheme(registered, tmp_path, tiny):
    cfg = tiny(f"schemes.run=[original, {NAME}]", f"schemes.options={{{NAME}: {{scale: 0.0}}}}",
               "evaluation.conditions=[original]", "evaluation.extra={}", "equilibrium.enabled=false")
    res = run_experiment(cfg, tmp_path / "run", progress=False)
    # every weight zero: the scheme's forecaster is not Original's, and neither are its costs
    assert res["schemes"][NAME]["original"]["per_sample"] != res["schemes"]["original"]["original"]["per_sample"]
    saved = torch.load(tmp_path / "run" / "models" / f"{NAME}.pt", weights_only=True)["state_dict"]
    weights = [k for k in saved if k.endswith(("weight", "bias"))]
    assert weights and all(torch.count_nonzero(saved[k]) == 0 for k in weights)


def test_scheme_configuration_errors_name_the_problem(registered, tiny):
    with pytest.raises(ConfigError, match=r"unknown scheme 'orignal' \(did you mean 'original'\?\)"):
        tiny("schemes.run=[orignal]")
    with pytest.raises(ConfigError, match=rf"schemes.options.*{NAME}.*not in schemes.run"):
        tiny("schemes.run=[original]", f"schemes.options={{{NAME}: {{scale: 2.0}}}}")
    with pytest.raises(ConfigError, match=r"schemes.options.test_copy_of.*scal"):
        tiny(f"schemes.run=[original, {NAME}]", f"schemes.options={{{NAME}: {{scal: 2.0}}}}")
    with pytest.raises(ConfigError, match=r"'epochs' in schemes.options.original. Accepted: \(none\)"):  # the built-in ones take none
        tiny("schemes.run=[original]", "evaluation.conditions=[original]", "schemes.options={original: {epochs: 3}}")
