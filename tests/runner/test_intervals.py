"""BCa intervals of a scheme's mean and the paired interval of the improvement percentage,
against scipy and against independent computations (issue 30, statistics)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as st

from robustgame.errors import ConfigError, ShapeError
from robustgame.results import stats
from robustgame.results.report import build_results, comparisons, format_table

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _skewed(n, seed):
    return np.random.default_rng(seed).lognormal(0.0, 1.0, n)


def _scipy_bca(x, n_resamples, seed, level=0.95):
    res = st.bootstrap((np.asarray(x),), np.mean, n_resamples=n_resamples, confidence_level=level, method="BCa",
                       rng=np.random.default_rng(seed))
    return res.confidence_interval.low, res.confidence_interval.high


@pytest.mark.parametrize(("n", "resamples"), [(40, 2000), (400, 6000)])  # 400 x 6000 is drawn in batches
def test_a_bca_interval_is_scipys(n, resamples):
    x = _skewed(n, n)
    got = stats.bca_interval(x, n_resamples=resamples, seed=5)
    assert got == pytest.approx(_scipy_bca(x, resamples, 5), rel=1e-12, abs=1e-12)
    assert stats.mean_ci(x, "bca", n_resamples=resamples, seed=5) == (pytest.approx(x.mean()), got)
    assert stats.bca_interval(x, n_resamples=resamples, seed=5) == got  # reproducible
    assert got != pytest.approx(stats.bca_interval(x, n_resamples=resamples, seed=6), rel=1e-9)  # the seed matters
    # on right-skewed costs BCa leans right of the percentile interval of the same resamples
    pct = st.bootstrap((x,), np.mean, n_resamples=resamples, method="percentile", rng=np.random.default_rng(5))
    assert got[1] > pct.confidence_interval.high
    # and the summary entry carries it
    entry = stats.summarize(x, "bca", n_resamples=resamples, seed=5)
    assert entry["ci95"] == list(got) and entry["mean"] == pytest.approx(x.mean())


def test_degenerate_samples_give_the_point_and_unknown_methods_are_named():
    assert stats.bca_interval([2.0, 2.0, 2.0, 2.0, 2.0, 2.0]) == (2.0, 2.0)
    with pytest.warns(stats.TooFewSamplesWarning):
        assert stats.mean_ci([3.0], "bca") == (3.0, (3.0, 3.0))
    with pytest.raises(Exception, match="'t', 'bootstrap', 'bca'"):
        stats.mean_ci([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], "bcaa")


def _pair(n=60, seed=0):
    g = np.random.default_rng(seed)
    base = g.lognormal(0.5, 0.8, n)
    robust = base * g.uniform(0.6, 1.1, n)
    return robust, base


def test_the_improvement_interval_is_scipys_paired_bca_and_contains_the_point():
    robust, base = _pair()
    point = stats.improvement_pct(robust.mean(), base.mean())
    lo, hi = stats.improvement_interval(robust, base, n_resamples=3000, seed=4)
    assert lo < point < hi
    ref = st.bootstrap((base, robust), lambda b, r, axis=-1: 100 * (b.mean(axis) - r.mean(axis)) / np.abs(b.mean(axis)),
                       paired=True, vectorized=True, n_resamples=3000, method="BCa", rng=np.random.default_rng(4))
    assert [lo, hi] == pytest.approx([ref.confidence_interval.low, ref.confidence_interval.high], rel=1e-12)
    assert stats.improvement_interval(robust, base, n_resamples=3000, seed=4) == [lo, hi]


def test_the_percentile_improvement_interval_is_a_hand_rolled_bootstrap_on_the_same_resamples():
    # scipy's paired bootstrap draws the row indices with rng.integers(0, n, (resamples, n))
    robust, base = _pair(n=37, seed=2)
    n, R, seed = robust.size, 2000, 9
    idx = np.random.default_rng(seed).integers(0, n, (R, n))
    mb, mr = base[idx].mean(axis=1), robust[idx].mean(axis=1)
    want = np.quantile(100 * (mb - mr) / np.abs(mb), [0.025, 0.975])
    got = stats.improvement_interval(robust, base, n_resamples=R, seed=seed, method="percentile")
    assert got == pytest.approx(want.tolist(), rel=1e-12)
    # the same resamples as the interval of the mean difference: its percentile ends from the same indices
    md = stats.paired_mean_test(robust, base, n_resamples=R, seed=seed, method="percentile")["mean_diff_ci95"]
    assert md == pytest.approx(np.quantile(mr - mb, [0.025, 0.975]).tolist(), rel=1e-12)


def test_degenerate_improvements():
    x = _skewed(20, 1)
    assert stats.improvement_interval(x, x) == [0.0, 0.0]  # no difference on any example
    assert stats.improvement_interval(np.full(10, 1.5), np.full(10, 2.0)) == [25.0, 25.0]  # constant costs
    assert stats.improvement_interval([1.0], [2.0]) == [50.0, 50.0]  # one pair (paired_mean_test warns beside it)
    assert stats.improvement_interval(np.ones(8), np.zeros(8)) == [None, None]  # no finite improvement
    with pytest.raises(ShapeError):
        stats.improvement_interval(x, x[:5])


def _schemes(n=30, seed=0):
    g = np.random.default_rng(seed)
    out = {}
    for i, s in enumerate(["original", "random", "robust"]):
        out[s] = {c: stats.summarize(g.lognormal(0.3 - 0.1 * i, 1.0, n)) for c in ("original", "ood")}
    return out


ROLES = {"original": "baseline", "random": "baseline", "robust": "robust"}


def test_results_carry_the_improvement_interval_beside_the_improvement_and_nothing_else_moves():
    schemes = _schemes()
    res = build_results({"name": "x"}, schemes, {}, {"total": 1.0}, roles=ROLES, n_resamples=2000, seed=3)
    for b in ("original", "random"):
        for c in ("original", "ood"):
            r, q = schemes["robust"][c]["per_sample"], schemes[b][c]["per_sample"]
            entry = res["comparisons"]["robust"][b][c]
            assert entry["improvement_pct_ci95"] == stats.improvement_interval(r, q, n_resamples=2000, seed=3)
            assert res["improvement_pct_ci95"][b][c] == entry["improvement_pct_ci95"]
            lo, hi = entry["improvement_pct_ci95"]
            assert lo <= entry["improvement_pct"] <= hi
            # the existing numbers are those computed without the new interval
            assert {k: entry[k] for k in ("mean_diff", "mean_diff_ci95", "t_p")} == \
                stats.paired_mean_test(r, q, n_resamples=2000, seed=3)
            assert entry["improvement_pct"] == res["improvement_pct"][b][c] == stats.improvement_pct(
                np.mean(r), np.mean(q))
    json.dumps(res, allow_nan=False)
    assert comparisons(schemes, roles=ROLES, n_resamples=2000, seed=3) == res["comparisons"]


def test_the_table_and_show_print_the_improvement_interval(tmp_path, capsys):
    from robustgame.analysis.tables import COMPACT_WIDTH
    from robustgame.cli import main

    res = build_results({"name": "x", "evaluation": {"ci": "bca"}}, _schemes(), {}, {"total": 1.0}, roles=ROLES,
                        n_resamples=500, seed=0)
    lo, hi = res["comparisons"]["robust"]["random"]["ood"]["improvement_pct_ci95"]
    imp = res["comparisons"]["robust"]["random"]["ood"]["improvement_pct"]
    cell = f"{imp:+.2f} % [{lo:+.3g}, {hi:+.3g}]"
    md = format_table(res)
    assert cell in md and "BCa bootstrap" in md and "paired BCa bootstrap interval" in md
    (tmp_path / "results.json").write_text(json.dumps(res))
    assert main(["show", str(tmp_path), "--compact"]) == 0
    out = capsys.readouterr().out
    assert cell in out and "improvement [95 % CI]" in out
    assert max(len(line) for line in out.splitlines()) <= COMPACT_WIDTH
    # a results.json from before the interval still prints (no brackets)
    for row in res["comparisons"]["robust"].values():
        for v in row.values():
            del v["improvement_pct_ci95"]
    assert f"{imp:+.2f} % (Wilcoxon" in format_table(res)


def test_evaluation_ci_bca_is_accepted_and_a_typo_is_named():
    from robustgame.runner import load_config

    assert load_config(CONFIGS / "arima_quick.yaml", ["evaluation.ci=bca"]).evaluation.ci == "bca"
    with pytest.raises(ConfigError, match=r"evaluation\.ci must be one of .*'bca'.*got 'bcaa' \(did you mean 'bca'\?\)"):
        load_config(CONFIGS / "arima_quick.yaml", ["evaluation.ci=bcaa"])


def test_a_run_with_ci_bca_reports_scipys_bca_intervals(tmp_path, tiny):
    from robustgame.runner import run_experiment

    cfg = tiny("schemes.run=[original, robust]", "evaluation.conditions=[original, ood]", "evaluation.ci=bca",
               "evaluation.bootstrap_samples=1000", "equilibrium.enabled=false", "evaluation.extra={}")
    res = run_experiment(cfg, tmp_path / "run", progress=False)
    seed = res["config"]["seed"]
    for s, conds in res["schemes"].items():
        for c, e in conds.items():
            assert e["ci95"] == pytest.approx(_scipy_bca(e["per_sample"], 1000, seed), rel=1e-12), (s, c)
    for c, ci in res["improvement_pct_ci95"]["original"].items():
        r, b = res["schemes"]["robust"][c]["per_sample"], res["schemes"]["original"][c]["per_sample"]
        assert ci == stats.improvement_interval(r, b, n_resamples=1000, seed=seed)
    assert "BCa bootstrap" in (tmp_path / "run" / "table.md").read_text()
