"""``robustgame gains``: the table of finished runs equals history_gains on their own data."""

from __future__ import annotations

import statistics

import pytest

from robustgame.cli import main
from robustgame.errors import ConfigError, UnknownComponentError
from robustgame.forecasters.gains import history_gains
from robustgame.analysis import load_run
from robustgame.runner import run_experiment
from robustgame.analysis.run_gains import gains_of_runs

SCHEMES = ["original", "random", "robust_pgd"]


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory, tiny):
    root = tmp_path_factory.mktemp("gains")
    paths = []
    for seed in (0, 1):
        out = root / f"seed{seed}"
        run_experiment(tiny(f"seed={seed}", f"schemes.run={SCHEMES}", "equilibrium.enabled=false",
                            "evaluation.conditions=[original]"), out, progress=False)
        paths.append(out)
    return paths


def test_the_gains_of_runs_are_each_forecasters_own_on_the_named_split(two_runs):
    table = gains_of_runs(two_runs, "noisier", lead=3, recent=4)  # an evaluation.extra test set
    assert list(table) == SCHEMES
    for i, path in enumerate(two_runs):
        run = load_run(path)
        noisier = run.experiment.data_ref(run.config.evaluation.extra["noisier"], "x").get("history")
        for s in SCHEMES:
            g = history_gains(run.forecaster(s), noisier, lead=3, recent=4)
            for k in ("total", "recent", "l1", "l2"):
                assert table[s][k][i] == pytest.approx(float(getattr(g, k).mean()), rel=1e-6)
    # the seeds' forecasters differ, so do their gains; and another split gives other numbers
    assert table["robust_pgd"]["l1"][0] != table["robust_pgd"]["l1"][1]
    assert gains_of_runs(two_runs[:1], "test", lead=3, recent=4)["original"]["l2"][0] != table["original"]["l2"][0]


def test_the_cli_prints_the_mean_and_spread_over_runs(two_runs, capsys):
    assert main(["gains", *map(str, two_runs), "--split", "ood", "--schemes", "original", "robust_pgd"]) == 0
    out = capsys.readouterr().out
    table = gains_of_runs(two_runs, "ood", ["original", "robust_pgd"], lead=5, recent=5)
    row = next(line for line in out.splitlines() if line.startswith("| robust_pgd |"))
    l1 = table["robust_pgd"]["l1"]
    assert f"{statistics.fmean(l1):.3f} ± {statistics.stdev(l1):.3f}" in row
    assert "| random |" not in out


def test_the_default_split_is_the_first_shifted_split_the_runs_conditions_read(two_runs, tiny, capsys):
    from robustgame.analysis.run_gains import default_split
    from robustgame.conditions.base import first_shifted

    # these runs score only the original test set: the gains are on it
    assert default_split(load_run(two_runs[0])) == "test"
    assert gains_of_runs(two_runs, lead=3, recent=4) == gains_of_runs(two_runs, "test", lead=3, recent=4)
    assert main(["gains", *map(str, two_runs), "--lead", "3", "--recent", "4"]) == 0
    assert "history gains on 'test'" in capsys.readouterr().out
    # the shipped conditions: OoD is the first shifted one (the closed-loop and real ones come later)
    assert first_shifted(tiny().evaluation.conditions, tiny()) == ("ood", "ood")
    assert first_shifted(["original", "adversarial", "attack"]) is None
    assert first_shifted(["original", "real", "ood"], tiny()) == ("real", "real")  # the configuration's order
    assert first_shifted(["noisier", "ood"]) == ("ood", "ood")  # an extra set is no registered condition


def test_an_unknown_split_or_scheme_is_a_named_error(two_runs, capsys):
    with pytest.raises(ConfigError, match=r"no split or extra test set 'odd'.*'ood'"):
        gains_of_runs(two_runs, "odd")
    with pytest.raises(UnknownComponentError, match=r"trained no \['oracle'\]"):
        gains_of_runs(two_runs, "ood", ["oracle"])
    assert main(["gains", str(two_runs[0]), "--split", "odd"]) == 2
    assert "no split or extra test set 'odd'" in capsys.readouterr().err
