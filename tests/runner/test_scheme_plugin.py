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
        self.requires = (source,)  # the runner checks that it runs first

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
    # a plugin's options are a top-level section named after it: its __init__'s keyword arguments
    cfg = tiny(f"schemes.run=[original, {NAME}]", f"{NAME}={{scale: 0.0}}",
               "evaluation.conditions=[original]", "evaluation.extra={}", "equilibrium.enabled=false")
    assert (cfg.section(NAME).source, cfg.section(NAME).scale) == ("original", 0.0)
    assert cfg.to_dict()[NAME] == {"source": "original", "scale": 0.0}  # saved with the run's config.yaml
    res = run_experiment(cfg, tmp_path / "run", progress=False)
    # every weight zero: the scheme's forecaster is not Original's, and neither are its costs
    assert res["schemes"][NAME]["original"]["per_sample"] != res["schemes"]["original"]["original"]["per_sample"]
    saved = torch.load(tmp_path / "run" / "models" / f"{NAME}.pt", weights_only=True)["state_dict"]
    weights = [k for k in saved if k.endswith(("weight", "bias"))]
    assert weights and all(torch.count_nonzero(saved[k]) == 0 for k in weights)


def test_scheme_configuration_errors_name_the_problem(registered, tiny):
    with pytest.raises(ConfigError, match=r"unknown scheme 'orignal' \(did you mean 'original'\?\)"):
        tiny("schemes.run=[orignal]")
    base = ("evaluation.conditions=[original]", "evaluation.extra={}")
    # the old place of a scheme's options is a named error that says where they are now
    with pytest.raises(ConfigError, match=r"schemes.options has moved: it is now a top-level section named after "
                                          r"the scheme"):
        tiny(f"schemes.run=[original, {NAME}]", f"schemes.options={{{NAME}: {{scale: 2.0}}}}", *base)
    with pytest.raises(ConfigError, match=r"'scal' \(did you mean 'scale'\?\) in section 'test_copy_of'. "
                                          r"Accepted: source, scale"):
        tiny(f"schemes.run=[original, {NAME}]", f"{NAME}={{scal: 2.0}}", *base)
    # a scheme's section is checked even where the run does not train the scheme
    with pytest.raises(ConfigError, match=r"'scal' \(did you mean 'scale'\?\) in section 'test_copy_of'"):
        tiny("schemes.run=[original]", f"{NAME}={{scal: 2.0}}", *base)
    with pytest.raises(ConfigError, match=r"section 'test_copy_of' must be a mapping of its options, got 3"):
        tiny(f"schemes.run=[original, {NAME}]", f"{NAME}=3", *base)
    with pytest.raises(ConfigError, match=r"test_copy_of.scale must be a number, got 'zero'"):  # types from __init__
        tiny(f"schemes.run=[original, {NAME}]", f"{NAME}.scale=zero", *base)
    with pytest.raises(ConfigError, match=r"'test_copy_o' \(did you mean 'test_copy_of'\?\) in the configuration"):
        tiny(f"schemes.run=[original, {NAME}]", "test_copy_o={scale: 2.0}", *base)
    with pytest.raises(ConfigError, match=r"'epochs' in section 'original'. Accepted: \(none\)"):  # Original takes none
        tiny("schemes.run=[original]", "original={epochs: 3}", *base)


class EarlyCopy(CopyOf):
    """The same, at stage 0: it would run before the scheme it reads."""

    stage = 0


def _registered(kind_name_obj):
    """Register (kind, name, obj) triples for one test, then remove them."""
    import contextlib

    @contextlib.contextmanager
    def ctx():
        for kind, name, obj in kind_name_obj:
            rg.register(kind, name)(obj)
        try:
            yield
        finally:
            for kind, name, _ in kind_name_obj:
                REGISTRY.unregister(kind, name)
    return ctx()


def test_a_scheme_must_run_after_the_schemes_it_reads(registered, tmp_path, tiny):
    from robustgame.runner.experiment import phases_for

    with _registered([("scheme", "test_early_copy", EarlyCopy)]):
        cfg = tiny("schemes.run=[test_early_copy, original]", "evaluation.conditions=[original]", "evaluation.extra={}")
        with pytest.raises(ConfigError, match=r"'test_early_copy' \(stage 0\) reads the model of 'original', which "
                                              r"runs after it; give EarlyCopy a later stage"):
            phases_for(cfg)
        cfg = tiny(f"schemes.run=[original, {NAME}]", f"{NAME}={{source: random}}",
                   "evaluation.conditions=[original]", "evaluation.extra={}")
        with pytest.raises(ConfigError, match=rf"'{NAME}' reads the model of 'random', which is not in schemes.run"):
            phases_for(cfg)
        # listed first, a stage-1 scheme still runs after the stage-0 one it reads
        names = [p.name for p in phases_for(tiny(f"schemes.run=[{NAME}, original]", "evaluation.conditions=[original]",
                                                 "evaluation.extra={}"))]
        assert names == ["pretrain", "finetune_original", NAME, "evaluate", "diagnostics"]


class NotAScheme:
    role, stage, needs_bound = "robust", 1, False


class BadRole(CopyOf):
    role = "robst"


class SamePhase(CopyOf):
    phase_name = "evaluate"


def test_schemes_that_cannot_run_are_named_errors_before_anything_runs(tiny):
    def factory(**kwargs):
        return NotAScheme()

    with _registered([("scheme", "test_factory", factory), ("scheme", "test_not_a_scheme", NotAScheme),
                      ("scheme", "test_bad_role", BadRole),
                      ("scheme", "pretrained", CopyOf), ("scheme", "test_same_phase", SamePhase)]):
        base = ["evaluation.conditions=[original]", "evaluation.extra={}"]
        with pytest.raises(ConfigError, match=r"'test_factory' is registered as .*, not a class; register the "
                                              r"scheme class"):
            tiny("schemes.run=[original, test_factory]", *base)
        with pytest.raises(ConfigError, match=r"'test_not_a_scheme' is registered as .*NotAScheme.*which is not a "
                                              r"subclass of robustgame.schemes.SchemeBase"):
            tiny("schemes.run=[original, test_not_a_scheme]", *base)
        with pytest.raises(ConfigError, match=r"'test_bad_role' has role 'robst'; a scheme's role is one of "
                                              r"\('baseline', 'robust', 'reference'\)"):
            tiny("schemes.run=[original, test_bad_role]", *base)
        with pytest.raises(ConfigError, match=r"'pretrained' is the name of one of the run's own phases or models"):
            tiny("schemes.run=[original, pretrained]", *base)
        with pytest.raises(ConfigError, match=r"names \['original'\] more than once"):
            tiny("schemes.run=[original, original]", *base)
        from robustgame.runner.experiment import phases_for

        with pytest.raises(ConfigError, match=r"two phases of this run are called \['evaluate'\]"):
            phases_for(tiny("schemes.run=[original, test_same_phase]", *base))


class SecondRobust(CopyOf):
    label = "Second"


def test_the_headline_comparison_is_the_first_robust_scheme_of_the_run(tmp_path, tiny):
    """No scheme is special to the driver: the headline (``improvement_pct``) is the first robust
    scheme in ``schemes.run`` order, a plugin one as much as a built-in one."""
    from robustgame.results.report import build_results, format_table

    rng = np.random.default_rng(0)
    per = {s: rng.random(12).tolist() for s in ("original", "test_second", "robust_pgd", "robust")}
    roles = {"original": "baseline", "test_second": "robust", "robust_pgd": "robust", "robust": "robust"}

    def improvement(robust: str) -> float:
        r, orig = np.array(per[robust]), np.array(per["original"])
        return 100 * (orig.mean() - r.mean()) / orig.mean()

    with _registered([("scheme", "test_second", SecondRobust)]):
        for order in (["original", "test_second", "robust_pgd", "robust"], ["robust", "original", "robust_pgd",
                                                                            "test_second"]):
            schemes = {s: {"original": {"mean": float(np.mean(per[s])), "ci95": [0.0, 1.0], "per_sample": per[s]}}
                       for s in order}
            res = build_results({"name": "t"}, schemes, {}, {}, "two-sided", roles)
            robust = [s for s in order if roles[s] == "robust"]
            assert list(res["comparisons"]) == robust
            assert res["improvement_pct"]["original"]["original"] == pytest.approx(improvement(robust[0]))
            for r in robust:
                assert res["comparisons"][r]["original"]["original"]["improvement_pct"] == pytest.approx(improvement(r))
            table = format_table(res)
            assert "| **Second** |" in table and "| **Robust** |" in table and "| **Robust (PGD)** |" in table
            assert "| Original |" in table
    # a results.json whose roles do not name a scheme: that scheme is a reference, compared with nothing
    res = build_results({"name": "t"}, schemes, {}, {}, "two-sided", {"original": "baseline", "robust": "robust"})
    assert list(res["comparisons"]) == ["robust"]
    table = format_table(res)
    assert "| **Robust** |" in table and "| Robust (PGD) |" in table and "| Original |" in table


def test_a_plugin_inner_max_scheme_guards_its_resumable_settings(tmp_path, tiny):
    """A plugin that trains like ``robust_pgd`` (a subclass of the built-in) reads ``pgd``: once
    its phase is done, a resumed run may not change ``pgd.iterations``, and a run stopped inside
    it may not be resumed with fewer steps than it already took, as for the built-in."""
    from robustgame.runner import RunInterrupted
    from robustgame.schemes.games import InnerMax

    name = "test_my_pgd"
    rg.register("scheme", name)(type("MyPGD", (InnerMax,), {"label": "My PGD"}))
    try:
        cfg = tiny(f"schemes.run=[original, {name}]", "evaluation.conditions=[original]", "evaluation.extra={}",
                   "equilibrium.enabled=false")
        out = tmp_path / "run"
        with pytest.raises(RunInterrupted):
            run_experiment(cfg, out, progress=False, stop_after=(name, 3))
        with pytest.raises(ConfigError, match=rf"phase '{name}' already ran 3 steps, more than pgd.iterations=2"):
            run_experiment(None, out, overrides=["pgd.iterations=2"], resume=True, progress=False)
        run_experiment(None, out, resume=True, progress=False)
        with pytest.raises(ConfigError, match=rf"cannot change pgd.iterations on resume: phase '{name}' is already done"):
            run_experiment(None, out, overrides=["pgd.iterations=8"], resume=True, progress=False)
    finally:
        REGISTRY.unregister("scheme", name)


def test_a_plugin_paper_game_leaves_the_papers_adversary_alone(tmp_path, tiny):
    """A plugin subclass of the paper's game runs after ``robust``; the ``adversarial`` condition
    must still use the adversary ``robust`` trained with: Robust's costs there are the same with
    and without the plugin in the run, and the plugin draws its own minibatches."""
    from robustgame.schemes.games import PaperGame

    name = "test_my_game"
    rg.register("scheme", name)(type("MyGame", (PaperGame,), {"label": "My game"}))
    try:
        common = ("evaluation.conditions=[original, adversarial]", "evaluation.extra={}", "equilibrium.enabled=false",
                  "game.batch_size=16")
        alone = run_experiment(tiny("schemes.run=[original, robust]", *common), tmp_path / "alone", progress=False)
        both = run_experiment(tiny(f"schemes.run=[original, robust, {name}]", *common), tmp_path / "both",
                              progress=False)
        for cond in ("original", "adversarial"):
            np.testing.assert_array_equal(both["schemes"]["robust"][cond]["per_sample"],
                                          alone["schemes"]["robust"][cond]["per_sample"])
        # same class, same start, different minibatch stream: a different forecaster
        assert not np.allclose(both["schemes"][name]["original"]["per_sample"],
                               both["schemes"]["robust"]["original"]["per_sample"])
    finally:
        REGISTRY.unregister("scheme", name)


def test_a_scheme_that_claims_a_driver_section_with_other_options_is_a_named_error(tiny):
    """A plugin whose section is one the driver owns (``game``), with options of its own, is
    refused by name: the two would read one section as two different things."""
    from dataclasses import dataclass

    @dataclass
    class Options:
        depth: int = 1

    class Claims(CopyOf):
        section = "game"
        options_class = Options

    with _registered([("scheme", "test_claims_game", Claims)]):
        with pytest.raises(ConfigError, match=r"scheme 'test_claims_game' claims section 'game', which is the "
                                              r"driver's own \(GameConfig\); give Claims.section another name"):
            tiny("schemes.run=[original]")
