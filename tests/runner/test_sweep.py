"""Sweeps on a local Ray instance: the summary against the runs' own results.json, resume of a
killed sweep (only the missing runs run again), and a failing run that does not stop the rest.

Ray starts once for the module (several seconds); every sweep here reuses it.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import stats as st

ray = pytest.importorskip("ray")

from robustgame.cli import main  # noqa: E402
from robustgame.errors import ConfigError  # noqa: E402
from robustgame.runner import load_config, run_experiment  # noqa: E402
from robustgame.sweeps.run import (  # noqa: E402
    ERROR_FILE, execute_run, parse_grid, parse_seeds, plan_sweep, plan_sweeps, run_state, run_sweep,
)
from robustgame.results.stats import stratified_wilcoxon_p  # noqa: E402
from robustgame.sweeps.summary import _fmt, _fmt_p, _label, min_attainable_p, summarize  # noqa: E402

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "arima_quick.yaml"
# the runner tests' tiny ARIMA set-up, without the equilibrium check and the real series (seconds per run)
TINY = [
    "name=tiny", "dataset.n_train=48", "dataset.n_test=24", "dataset.n_ood=24", "dataset.n_extra=48",
    "forecaster.hidden_size=16", "adversary.hidden_size=16",
    "pretrain.epochs=3", "pretrain.batch_size=16", "finetune.epochs=2", "finetune.batch_size=16",
    "game.iterations=4", "evaluation.n_trajectories=1", "evaluation.conditions=[original,ood,adversarial]",
    "equilibrium.enabled=false", "schemes.run=[original,data_added,random,robust]", "evaluation.extra={}",
    "selection.data=null",
]
GRID = ["game.lambda_f=1,4"]
BASELINES = ("original", "data_added", "random")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def swept(local_ray, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "s"
    plan = plan_sweep(CONFIG, "0-1", GRID, out, TINY)
    summary = run_sweep(plan, echo=None)
    return plan, summary


# -- parsing and planning (no Ray) ------------------------------------------------------------
def test_seed_lists_and_grids_parse_like_the_command_line():
    assert parse_seeds("0-3,7,2") == [0, 1, 2, 3, 7]
    assert parse_seeds("5") == [5]
    for bad in ("3-1", "a", "0-", ""):
        with pytest.raises(ConfigError):
            parse_seeds(bad)
    grid = parse_grid(["game.lambda_f=1,2.5,5", "controller.u_min=[-1.0],[-2.0]", "name=a,b"])
    assert grid == {"game.lambda_f": [1, 2.5, 5], "controller.u_min": [[-1.0], [-2.0]], "name": ["a", "b"]}
    for bad in (["game.lambda_f"], ["game.lambda_f=1,,2"], ["seed=1,2"], ["game.lambda_f=1,1"],
                ["game.lambda_f=1", "game.lambda_f=2"]):
        with pytest.raises(ConfigError):
            parse_grid(bad)


def test_the_plan_is_the_product_of_the_grid_and_the_seeds_and_checks_every_configuration(tmp_path):
    plan = plan_sweep(CONFIG, [0, 2], ["game.lambda_f=1,5", "game.lambda_a=3"], tmp_path, TINY)
    assert len(plan.runs) == 4 and plan.seeds == [0, 2]
    for run in plan.runs:
        cfg = load_config(CONFIG, TINY + [f"game.lambda_f={run.values['game.lambda_f']}", "game.lambda_a=3",
                                          f"seed={run.seed}"])
        assert run.config == json.loads(json.dumps(cfg.to_dict()))
        assert run.out_dir == tmp_path.absolute() / "runs" / run.point / f"seed{run.seed}"
    assert len({r.out_dir for r in plan.runs}) == 4
    with pytest.raises(ConfigError, match="seed"):
        plan_sweep(CONFIG, [0], GRID, tmp_path, TINY + ["seed=3"])
    with pytest.raises(ConfigError, match="both swept"):
        plan_sweep(CONFIG, [0], GRID, tmp_path, TINY + ["game.lambda_f=2"])
    with pytest.raises(ConfigError, match=r"grid point game\.lambda_f=-1.*lambda_f must be"):
        plan_sweep(CONFIG, [0], ["game.lambda_f=1,-1"], tmp_path, TINY)
    # without a configuration file the CLI continues the sweep saved in --out, and there is none here
    assert main(["sweep", "--out", str(tmp_path / "none")]) == 2
    assert main(["sweep", "--seeds", "0-1", "--out", str(tmp_path / "none")]) == 2
    assert not (tmp_path / "none").exists()


def test_ray_is_imported_only_when_a_sweep_runs():
    code = ("import sys, robustgame, robustgame.cli, robustgame.sweeps.run, robustgame.sweeps.summary; "
            "robustgame.cli._parser(); print('ray' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_floor_of_the_across_seed_test_is_the_exact_wilcoxon_minimum():
    for n in (2, 5, 6, 8):
        d = np.arange(1.0, n + 1)  # every difference of one sign: the smallest p there is
        assert min_attainable_p(n) == pytest.approx(st.wilcoxon(d, np.zeros(n), method="exact").pvalue)
        assert min_attainable_p(n, "less") == pytest.approx(
            st.wilcoxon(-d, np.zeros(n), method="exact", alternative="less").pvalue)
    assert min_attainable_p(5) > 0.05 > min_attainable_p(6)


def test_a_retried_task_continues_what_its_first_attempt_left(tmp_path):
    # Ray retries a task whose worker died; the task looks at its folder itself (no Ray needed here)
    (run,) = plan_sweep(CONFIG, [5], [], tmp_path, TINY).runs
    with pytest.raises(KeyboardInterrupt):
        run_experiment(load_config(data=run.config), run.out_dir, progress=False,
                       stop_after=("finetune_original", -1))
    res = execute_run(run.config, str(run.out_dir), resume=False)
    assert res["status"] == "finished" and res["error"] is None
    log = (run.out_dir / "run.log").read_text()
    assert "resuming" in log and "done: pretrain, finetune_original)" in log
    mtime = (run.out_dir / "results.json").stat().st_mtime_ns
    assert execute_run(run.config, str(run.out_dir), resume=False)["status"] == "finished"
    assert (run.out_dir / "results.json").stat().st_mtime_ns == mtime  # finished: not run again


# -- the tiny sweep -------------------------------------------------------------------------------
def _results(plan):
    out = {}
    for run in plan.runs:
        out.setdefault(run.point, {})[run.seed] = json.loads((run.out_dir / "results.json").read_text())
    return out


def _check_summary(summary, plan, alpha):
    by_point = _results(plan)
    assert summary["n_runs"] == summary["n_finished"] == 4 and summary["n_failed"] == summary["n_missing"] == 0
    for p in summary["points"]:
        runs = by_point[p["point"]]
        seeds = sorted(runs)
        assert p["seeds"] == seeds == [0, 1]
        for seed, res in runs.items():  # the grid's value and the seed reached the run
            assert res["config"]["seed"] == seed
            assert res["config"]["game"]["lambda_f"] == p["values"]["game.lambda_f"]
        for s, conds in p["schemes"].items():
            for c, e in conds.items():
                per_seed = np.array([runs[k]["schemes"][s][c]["mean"] for k in seeds])
                assert e["per_seed"] == pytest.approx(per_seed.tolist(), rel=1e-12)
                assert e["mean"] == pytest.approx(per_seed.mean(), rel=1e-12)
                lo, hi = st.t.interval(0.95, df=len(seeds) - 1, loc=per_seed.mean(), scale=st.sem(per_seed))
                assert e["ci95"] == pytest.approx([lo, hi], rel=1e-9)
        for b in BASELINES:
            for c in p["schemes"]["robust"]:
                rm = np.array([runs[k]["schemes"]["robust"][c]["mean"] for k in seeds])
                bm = np.array([runs[k]["schemes"][b][c]["mean"] for k in seeds])
                assert p["improvement_pct"][b][c] == pytest.approx(100 * (bm.mean() - rm.mean()) / abs(bm.mean()))
                assert p["wilcoxon_p_per_seed"][b][c] == [runs[k]["wilcoxon_p"][b][c] for k in seeds]
                assert p["improvement_pct_per_seed"][b][c] == pytest.approx((100 * (bm - rm) / np.abs(bm)).tolist())
                # the per-seed verdict uses the test of means: scipy's paired t-test on the run's per-sample costs
                t_p = [st.ttest_rel(runs[k]["schemes"]["robust"][c]["per_sample"],
                                    runs[k]["schemes"][b][c]["per_sample"]).pvalue for k in seeds]
                assert p["t_p_per_seed"][b][c] == pytest.approx(t_p, rel=1e-9)
                wins = sum(bool(rm[i] < bm[i] and t_p[i] < alpha) for i, k in enumerate(seeds))
                share = p["significant_share"][b][c]
                assert {k: share[k] for k in ("share", "count", "n")} == {"share": wins / 2, "count": wins, "n": 2}
                assert "t-test" in share["test"]
                wins = sum(bool(rm[i] < bm[i] and runs[k]["wilcoxon_p"][b][c] < alpha) for i, k in enumerate(seeds))
                assert p["significant_share_wilcoxon"][b][c] == {"share": wins / 2, "count": wins, "n": 2}
                ac = p["across_seeds"][b][c]
                assert ac["p"] == pytest.approx(st.wilcoxon(rm, bm).pvalue)
                # the pooled test: the runs' own per-sample costs, one stratum per seed
                strata = [(runs[k]["schemes"]["robust"][c]["per_sample"], runs[k]["schemes"][b][c]["per_sample"])
                          for k in seeds]
                assert p["pooled_over_seeds"][b][c] == pytest.approx(stratified_wilcoxon_p(strata))
                assert ac["min_attainable_p"] == 0.5 and ac["underpowered"] == (0.5 >= alpha)


def test_the_sensitivity_map_defaults_to_the_last_baseline_on_the_first_shifted_condition():
    import json

    from robustgame.sweeps.summary import _default_comparison

    summary = json.loads((Path(__file__).resolve().parents[2] / "docs/sweeps/summary_arima_quick.json").read_text())
    baselines = list(summary["points"][0]["improvement_pct"])
    assert baselines == ["original", "data_added", "random"]
    assert _default_comparison(summary) == ("random", "ood")
    assert _default_comparison({"points": [{"improvement_pct": {}}]}) == (None, None)


def test_the_summary_matches_the_runs_results(swept):
    plan, summary = swept
    _check_summary(summary, plan, 0.05)
    on_disk = json.loads((plan.out / "summary.json").read_text())
    assert on_disk["points"] == json.loads(json.dumps(summary["points"]))
    assert (plan.out / "sensitivity.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (plan.out / "summary.md").read_text()
    assert "Rests on 4 of 4 runs" in md and "underpowered" in md
    # the per-seed tables: one row per seed with the run's own improvement and p, bold where it wins
    by_point = _results(plan)
    point = summary["points"][0]
    res = by_point[point["point"]][1]
    imp, pv = point["improvement_pct_per_seed"]["random"]["ood"][1], res["wilcoxon_p"]["random"]["ood"]
    block = md.split(f"Robust vs Random, {_label(point['values'])}:")[1].split("\n\n")[1]
    row = next(line for line in block.splitlines() if line.startswith("| 1 |"))
    cell = row.split(" | ")[1 + list(point["schemes"]["robust"]).index("ood")].strip(" |")
    tp = res["comparisons"]["robust"]["random"]["ood"]["t_p"]
    assert tp == pytest.approx(st.ttest_rel(res["schemes"]["robust"]["ood"]["per_sample"],
                                            res["schemes"]["random"]["ood"]["per_sample"]).pvalue, rel=1e-9)
    assert cell.strip("*") == f"{_fmt(imp)} % (t {_fmt_p(tp)}, W {_fmt_p(pv)})"
    assert cell.startswith("**") == (imp > 0 and tp < 0.05)  # the verdict uses the test of means


def test_the_sweep_writes_every_runs_numbers_as_one_csv_and_show_prints_its_summary(swept, capsys):
    import csv

    from robustgame.analysis import load_sweep

    plan, summary = swept
    with open(plan.out / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[:3] == ["point", "game.lambda_f", "seed"]
    by_point = _results(plan)
    conds = ["original", "ood", "adversarial"]
    assert len(rows) == len(plan.runs) * 4 * len(conds)  # runs x schemes x conditions
    for row in rows:
        res = by_point[row["point"]][int(row["seed"])]
        e = res["schemes"][row["scheme"]][row["condition"]]
        assert float(row["mean"]) == e["mean"] and float(row["ci_low"]) == e["ci95"][0]
        assert int(row["n"]) == len(e["per_sample"]) and float(row["game.lambda_f"]) == res["config"]["game"]["lambda_f"]
        if row["scheme"] in BASELINES:
            comp = res["comparisons"]["robust"][row["scheme"]][row["condition"]]
            assert float(row["improvement_pct"]) == comp["improvement_pct"]
            lo, hi = comp["improvement_pct_ci95"]
            assert (float(row["improvement_ci_low"]), float(row["improvement_ci_high"])) == (lo, hi)
    assert len(load_sweep(plan.out)) == len(rows)
    assert main(["show", str(plan.out)]) == 0
    assert capsys.readouterr().out == (plan.out / "summary.md").read_text()


@pytest.mark.parametrize("alpha", [0.5, 1.0])
def test_the_significant_share_follows_alpha(swept, alpha):
    # at alpha = 1 every seed with a lower Robust mean counts, so both branches of the share are exercised
    plan, _ = swept
    _check_summary(summarize(plan, alpha=alpha), plan, alpha)


def test_a_restarted_sweep_runs_only_the_missing_runs(swept, tmp_path):
    plan0, _ = swept
    out = tmp_path / "s"
    shutil.copytree(plan0.out, out)
    plan = plan_sweep(CONFIG, "0-1", GRID, out, TINY)
    before = {r.label: json.loads((r.out_dir / "results.json").read_text()) for r in plan.runs}
    # one run killed after it finished training but before results.json (its checkpoint is whole) ...
    lost = plan.runs[1]
    (lost.out_dir / "results.json").unlink()
    # ... and one killed in the middle (after pre-training): its folder holds only that checkpoint
    killed = plan.runs[2]
    shutil.rmtree(killed.out_dir)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the Ray tasks, so the resumed run repeats the same numbers
    try:
        with pytest.raises(KeyboardInterrupt):
            run_experiment(load_config(data=killed.config), killed.out_dir, progress=False,
                           stop_after=("pretrain", -1))
    finally:
        torch.set_num_threads(threads)
    assert run_state(killed.out_dir, killed.config) == "resumable"
    mtimes = {r.label: (r.out_dir / "results.json").stat().st_mtime_ns for r in plan.runs if r not in (lost, killed)}

    code = main(["sweep", str(CONFIG), *TINY, "--seeds", "0-1", "--grid", *GRID, "--out", str(out)])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["this_invocation"]["ran"] == sorted([lost.label, killed.label])
    for r in plan.runs:
        if r.label in mtimes:
            assert (r.out_dir / "results.json").stat().st_mtime_ns == mtimes[r.label]
        assert run_state(r.out_dir, r.config) == "finished"
    log = (killed.out_dir / "run.log").read_text()
    assert "resuming" in log and "[pretrain]" not in log.split("resuming", 1)[1]  # continued, not restarted
    for r in (lost, killed):
        now = json.loads((r.out_dir / "results.json").read_text())
        for s, conds in before[r.label]["schemes"].items():
            for c, e in conds.items():
                assert now["schemes"][s][c]["mean"] == pytest.approx(e["mean"], rel=1e-5)
    _check_summary(summary, plan, 0.05)
    # nothing left to do: a third start, from the plan saved in --out alone, runs nothing
    assert main(["sweep", "--out", str(out)]) == 0
    again = json.loads((out / "summary.json").read_text())
    assert again["this_invocation"]["ran"] == [] and again["n_finished"] == 4
    assert again["points"] == summary["points"]
    # the wall time of the calls that ran something survives a call that only re-summarises
    assert [c["n_ran"] for c in again["calls"]] == [4, 2]
    assert again["wall_s_total"] == pytest.approx(sum(c["wall_s"] for c in again["calls"]))


def test_a_failing_run_is_recorded_and_the_others_finish(local_ray, tmp_path):
    # u_min above u_max passes the configuration check but fails when the controller is built
    plan = plan_sweep(CONFIG, [0], ["controller.u_min=[-1.0],[5.0]"], tmp_path / "f", TINY)
    summary = run_sweep(plan, echo=None)
    good, bad = plan.runs
    assert summary["n_runs"] == 2 and summary["n_finished"] == 1 and summary["n_failed"] == 1
    assert run_state(good.out_dir, good.config) == "finished"
    assert [(f["point"], f["seed"]) for f in summary["failed"]] == [(bad.point, 0)]
    assert "u_min > u_max" in summary["failed"][0]["error"]
    text = (bad.out_dir / ERROR_FILE).read_text()
    assert "u_min > u_max" in text and "Traceback" in text
    points = {p["point"]: p for p in summary["points"]}
    assert points[bad.point]["n_seeds"] == 0 and points[bad.point]["failed_seeds"] == [0]
    assert points[good.point]["n_seeds"] == 1
    assert math.isfinite(points[good.point]["improvement_pct"]["random"]["ood"])
    md = (tmp_path / "f" / "summary.md").read_text()
    assert "Rests on 1 of 2 runs" in md and "u_min > u_max" in md
    # a failed run has not finished, so a restart tries it again (and only it)
    again = run_sweep(plan, echo=None)
    assert again["this_invocation"]["ran"] == [bad.label] and again["n_failed"] == 1


def test_without_a_shared_file_system_the_runs_files_come_back(local_ray, tmp_path):
    # --send-files: the task runs in a temporary folder on its worker and returns its files
    plan = plan_sweep(CONFIG, [3], [], tmp_path / "sf", TINY)
    summary = run_sweep(plan, send_files=True, echo=None)
    (run,) = plan.runs
    assert summary["n_finished"] == 1 and run_state(run.out_dir, run.config) == "finished"
    for name in ("results.json", "table.md", "config.yaml", "run.log", "costs.png"):
        assert (run.out_dir / name).is_file(), name
    assert not (run.out_dir / "checkpoints").exists()
    assert str(run.out_dir) not in (run.out_dir / "run.log").read_text()  # it ran elsewhere
    results = json.loads((run.out_dir / "results.json").read_text())
    assert results["config"]["seed"] == 3
    assert summary["points"][0]["schemes"]["robust"]["ood"]["mean"] == results["schemes"]["robust"]["ood"]["mean"]


def test_several_sweeps_share_one_pool_and_each_keeps_its_own_summary(local_ray, tmp_path):
    # two configuration files (the second with a different lambda_f) in one call, one run at a
    # time so the start order is visible: every run of the first file starts before the second's
    first, second = tmp_path / "first.yaml", tmp_path / "second.yaml"
    first.write_text(CONFIG.read_text())
    second.write_text(CONFIG.read_text().replace("lambda_f: 2.0", "lambda_f: 4.0"))
    assert "lambda_f: 4.0" in second.read_text()
    out = tmp_path / "both"
    code = main(["sweep", str(first), str(second), *TINY, "--seeds", "0-1", "--out", str(out), "--max-concurrent", "1"])
    assert code == 0
    summaries = {n: json.loads((out / n / "summary.json").read_text()) for n in ("first", "second")}
    finished = {}
    for name, lam in (("first", 2.0), ("second", 4.0)):
        s = summaries[name]
        assert s["n_runs"] == 2 and s["n_finished"] == 2  # its own runs only
        call = s["calls"][-1]
        assert call["shared_with"] == [str((out / n).absolute()) for n in ("first", "second")]
        walls = []
        for seed in (0, 1):
            run_dir = out / name / "runs" / "base" / f"seed{seed}"
            res = json.loads((run_dir / "results.json").read_text())
            assert res["config"]["game"]["lambda_f"] == lam and res["config"]["seed"] == seed
            finished[(name, seed)] = (run_dir / "results.json").stat().st_mtime_ns
            walls.append(res["timing_s"]["total"])
        # the sweep's own run time is its runs' (each task's wall time includes a little more than
        # the run's), and no more than the call's: one run at a time, so tasks never overlapped.
        # (A fixed allowance above the runs' time failed once on a loaded machine.)
        assert sum(walls) <= call["core_s"] <= call["wall_s"]
        assert s["points"][0]["schemes"]["robust"]["ood"]["per_seed"] == pytest.approx(
            [json.loads((out / name / "runs" / "base" / f"seed{k}" / "results.json").read_text())
             ["schemes"]["robust"]["ood"]["mean"] for k in (0, 1)])
    assert max(finished[("first", k)] for k in (0, 1)) < min(finished[("second", k)] for k in (0, 1))
    assert "together with 1 other sweep" in (out / "first" / "summary.md").read_text()
    # one table of both sweeps' runs in the group folder, the sweep's name first
    from robustgame.analysis import load_sweep

    group = (out / "runs.csv").read_text().splitlines()
    assert group[0].startswith("sweep,point,seed,scheme,")
    assert {line.split(",")[0] for line in group[1:]} == {"first", "second"}
    assert len(group) - 1 == len(load_sweep(out)) == 2 * 2 * 4 * 3  # sweeps x seeds x schemes x conditions
    # started again from the directory alone, both plans are found and nothing runs
    assert main(["sweep", "--out", str(out)]) == 0
    again = json.loads((out / "second" / "summary.json").read_text())
    assert again["this_invocation"]["ran"] == [] and again["n_finished"] == 2


def test_several_sweeps_need_distinct_file_names(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for d in ("a", "b"):
        (tmp_path / d / "x.yaml").write_text(CONFIG.read_text())
    with pytest.raises(ConfigError, match="two configuration files are named 'x'"):
        plan_sweeps([tmp_path / "a" / "x.yaml", tmp_path / "b" / "x.yaml"], "0", [], tmp_path / "out", TINY)
