"""Sweeps beyond the grid (issue 30): random search spaces, GPUs per run, ``robustgame show`` on a
sweep folder, and every run's numbers as one table (``runs.csv``, ``robustgame.analysis.load_sweep``).

Most tests plan a sweep and write its runs' ``results.json`` from synthetic per-sample costs
(no training, no Ray); one runs a two-run random search on a one-CPU Ray instance.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from robustgame.cli import main
from robustgame.configuration.loader import dump_config
from robustgame.errors import ConfigError
from robustgame.results import stats
from robustgame.results.report import build_results
from robustgame.runner.rundir import RunDir
from robustgame.sweeps import run as sweep_run
from robustgame.sweeps.plan import PLAN_FILE, load_plan, plan_sweep
from robustgame.sweeps.space import parse_space, sample_points
from robustgame.sweeps.summary import format_summary, summarize, write_summary
from robustgame.sweeps.table import COLUMNS, RUNS_CSV, write_runs_csv

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "arima_quick.yaml"
TINY = [  # tests/runner/test_sweep.py's tiny set-up
    "name=tiny", "dataset.n_train=48", "dataset.n_test=24", "dataset.n_ood=24", "dataset.n_extra=48",
    "forecaster.hidden_size=16", "adversary.hidden_size=16",
    "pretrain.epochs=3", "pretrain.batch_size=16", "finetune.epochs=2", "finetune.batch_size=16",
    "game.iterations=4", "evaluation.n_trajectories=1", "evaluation.conditions=[original,ood]",
    "equilibrium.enabled=false", "schemes.run=[original,random,robust]", "evaluation.extra={}",
    "selection.data=null",
]
TINY_FREE = [o for o in TINY if not o.startswith("forecaster.hidden_size")]  # for spaces that sample it
SPACE = ["game.lambda_f=loguniform:0.1,10", "pgd.lr=uniform(1e-3,4e-3)", "forecaster.hidden_size=choice:16,32"]
ROLES = {"original": "baseline", "random": "baseline", "robust": "robust"}


# -- search spaces --------------------------------------------------------------------------------
def test_the_three_distributions_parse_in_both_spellings_and_mistakes_are_named():
    space = parse_space(SPACE + ["model.kind=choice([1, 2], [3])"])
    assert [(k, d.kind, d.args) for k, d in space.items()] == [
        ("game.lambda_f", "loguniform", [0.1, 10.0]), ("pgd.lr", "uniform", [1e-3, 4e-3]),
        ("forecaster.hidden_size", "choice", [16, 32]), ("model.kind", "choice", [[1, 2], [3]])]
    assert parse_space({"game.lambda_f": "loguniform(0.1, 10)"})["game.lambda_f"].args == [0.1, 10.0]
    for bad, msg in [("game.lambda_f=logunifrom:0.1,10", r"did you mean 'loguniform'"),
                     ("game.lambda_f=loguniform:0,10", "positive low end"),
                     ("game.lambda_f=uniform:2,1", "low < high"),
                     ("game.lambda_f=uniform:1", "two numbers"),
                     ("game.lambda_f=choice:1,1", "twice"),
                     ("game.lambda_f=0.5", "write a distribution"),
                     ("seed=choice:1,2", "--seeds"),
                     ("game.lambda_f", "key.sub=DIST")]:
        with pytest.raises(ConfigError, match=msg):
            parse_space([bad])
    with pytest.raises(ConfigError, match="twice"):
        parse_space(["a.b=uniform:0,1", "a.b=uniform:0,2"])


def test_points_are_drawn_from_their_distributions_and_fixed_by_the_search_seed():
    space = parse_space(SPACE)
    pts = sample_points(space, 200, search_seed=3)
    assert pts == sample_points(space, 200, search_seed=3)
    assert pts != sample_points(space, 200, search_seed=4)
    lam = np.array([p["game.lambda_f"] for p in pts])
    lr = np.array([p["pgd.lr"] for p in pts])
    assert lam.min() >= 0.1 and lam.max() <= 10 and lr.min() >= 1e-3 and lr.max() <= 4e-3
    assert {p["forecaster.hidden_size"] for p in pts} == {16, 32}
    # log-uniform: log λ is uniform on [log 0.1, log 10], so about half the points lie below 1
    assert 0.35 < np.mean(lam < 1.0) < 0.65 and 0.35 < np.mean(lr < 2.5e-3) < 0.65
    for v in np.concatenate([lam, lr]):  # 4 significant digits
        assert float(f"{v:.4g}") == v
    # the draw is numpy's default_rng(search_seed), key by key in order
    g = np.random.default_rng(3)
    first = [math.exp(g.uniform(math.log(0.1), math.log(10))), g.uniform(1e-3, 4e-3), [16, 32][int(g.integers(2))]]
    assert pts[0] == {"game.lambda_f": float(f"{first[0]:.4g}"), "pgd.lr": float(f"{first[1]:.4g}"),
                      "forecaster.hidden_size": first[2]}


def test_a_sampled_point_is_a_point_like_a_grid_point_and_sweep_yaml_keeps_it(tmp_path, monkeypatch):
    out = tmp_path / "s"
    plan = plan_sweep(CONFIG, "0-1", ["game.lambda_a=1,2"], out, TINY_FREE, sample=SPACE, num_samples=3,
                      search_seed=7)
    assert len(plan.sampled) == 3 and len(plan.points) == 2 * 3 and len(plan.runs) == 2 * 3 * 2
    for run in plan.runs:
        assert set(run.values) == {"game.lambda_a", "game.lambda_f", "pgd.lr", "forecaster.hidden_size"}
        assert run.config["game"]["lambda_f"] == run.values["game.lambda_f"]
        assert run.config["pgd"]["lr"] == run.values["pgd.lr"]
        assert run.config["forecaster"]["hidden_size"] == run.values["forecaster.hidden_size"]
        assert run.config["game"]["lambda_a"] == run.values["game.lambda_a"] and run.config["seed"] == run.seed
    drawn = [{k: p[k] for k in ("game.lambda_f", "pgd.lr", "forecaster.hidden_size")} for p in plan.sampled]
    assert drawn == sample_points(parse_space(SPACE), 3, 7)
    out.mkdir()
    (out / PLAN_FILE).write_text(dump_config(plan.to_dict()))
    saved = (out / PLAN_FILE).read_text()
    assert "search_seed: 7" in saved and "sampled:" in saved
    # a resumed sweep runs the points that sweep.yaml holds, without drawing again
    import robustgame.sweeps.space as space_mod

    monkeypatch.setattr(space_mod, "sample_points", lambda *a, **k: pytest.fail("drew again"))
    again = load_plan(out)
    assert [(r.point, r.seed, r.config) for r in again.runs] == [(r.point, r.seed, r.config) for r in plan.runs]
    assert again.sample == plan.sample and again.sampled == plan.sampled


def test_repeated_choices_run_once_and_conflicts_are_named(tmp_path):
    plan = plan_sweep(CONFIG, "0", [], tmp_path, TINY_FREE, sample=["forecaster.hidden_size=choice:16,32"],
                      num_samples=12)
    assert sorted(p["forecaster.hidden_size"] for p in plan.sampled) == [16, 32]  # 12 drawn, 2 distinct
    assert plan.num_samples == 12
    with pytest.raises(ConfigError, match="both on the grid"):
        plan_sweep(CONFIG, "0", ["game.lambda_f=1,2"], tmp_path, TINY, sample=["game.lambda_f=uniform:1,2"])
    with pytest.raises(ConfigError, match="both sampled"):
        plan_sweep(CONFIG, "0", [], tmp_path, TINY + ["game.lambda_f=3"], sample=["game.lambda_f=uniform:1,2"])
    with pytest.raises(ConfigError, match="needs a search space"):
        plan_sweep(CONFIG, "0", [], tmp_path, TINY, num_samples=4)
    with pytest.raises(ConfigError, match=r"point .*, seed 0: .*lambda_f"):
        plan_sweep(CONFIG, "0", [], tmp_path, TINY, sample=["game.lambda_f=uniform:-5,-1"])
    # the command line: a mistyped distribution is an input error (exit 2) before anything is written
    assert main(["sweep", str(CONFIG), *TINY, "--sample", "game.lambda_f=logunifrom:0.1,10", "--out",
                 str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
    assert main(["sweep", "--num-samples", "3", "--out", str(tmp_path / "y")]) == 2


# -- GPUs per run ---------------------------------------------------------------------------------
def test_a_cuda_run_asks_for_a_gpu_and_a_cpu_run_for_none():
    gpus = sweep_run.gpus_per_run
    assert gpus({"device": "cpu"}) == 0 and gpus({"device": "cuda"}) == 1 and gpus({"device": "cuda:0"}) == 1
    assert gpus({"device": "cuda"}, 0.5) == 0.5 and gpus({"device": "cuda:1"}, 2) == 2
    for cfg, n, msg in [({"device": "cuda"}, 0, "hides every GPU"), ({"device": "cuda:1"}, None, "numbered from 0"),
                        ({"device": "cpu"}, -1, ">= 0")]:
        with pytest.raises(ConfigError, match=msg):
            gpus(cfg, n)


class _FakeRay:
    """What _dispatch uses of Ray: remote(), .options(), .remote(), wait() and get(), recorded."""

    def __init__(self, gpus=0):
        self.calls, self.gpus = [], gpus

    def cluster_resources(self):
        return {"CPU": 2.0, **({"GPU": float(self.gpus)} if self.gpus else {})}

    def remote(self, **kw):
        fake = self

        class Task:
            def __init__(self, opts):
                self.opts = opts

            def options(self, **more):
                return Task({**self.opts, **more})

            def remote(self, config, out_dir, *args):
                fake.calls.append((out_dir, self.opts))
                return out_dir

        return lambda fn: Task(dict(kw))

    def wait(self, refs, num_returns=1, timeout=None):
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        return {"status": "finished", "error": None, "traceback": None, "wall_s": 0.0, "files": None}


def test_each_task_asks_ray_for_the_gpus_of_its_run(tmp_path):
    plan = plan_sweep(CONFIG, "0", ["device=cpu,cuda"], tmp_path, TINY)
    gpus = {str(r.out_dir): sweep_run.gpus_per_run(r.config) for r in plan.runs}
    fake = _FakeRay(gpus=1)
    sweep_run._dispatch(fake, [(r, False) for r in plan.runs], 1, None, False, lambda m: None, gpus)
    asked = {Path(d).parent.name: opts for d, opts in fake.calls}
    assert asked["device=cpu"] == {"num_cpus": 1, "max_retries": 1}
    assert asked["device=cuda"] == {"num_cpus": 1, "max_retries": 1, "num_gpus": 1.0}
    sweep_run._check_gpus(fake, 1.0)
    with pytest.raises(ConfigError, match="no GPU"):
        sweep_run._check_gpus(_FakeRay(gpus=0), 1.0)


def test_a_cuda_sweep_where_ray_sees_no_gpu_stops_before_any_run(tmp_path, monkeypatch, capsys):
    fake = _FakeRay(gpus=0)
    monkeypatch.setitem(sys.modules, "ray", types.SimpleNamespace(cluster_resources=fake.cluster_resources,
                                                                  shutdown=lambda: None))
    monkeypatch.setattr(sweep_run, "_init_ray", lambda address, num_cpus: False)
    monkeypatch.setattr(sweep_run, "_dispatch", lambda *a, **k: pytest.fail("a run started"))
    out = tmp_path / "gpu"
    assert main(["sweep", str(CONFIG), *TINY, "device=cuda", "--seeds", "0", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "device is CUDA" in err and "no GPU" in err
    assert not (out / "runs").exists()


# -- runs.csv, load_sweep, show ---------------------------------------------------------------------
def _fake_finished(plan, ci="t"):
    """Write a complete results.json into every run folder of ``plan`` (synthetic costs)."""
    for k, run in enumerate(plan.runs):
        g = np.random.default_rng(k)
        conds = run.config["evaluation"]["conditions"]
        schemes = {s: {c: stats.summarize(g.lognormal(0.5 - 0.2 * (s == "robust"), 0.8, 24), ci) for c in conds}
                   for s in run.config["schemes"]["run"]}
        res = build_results(run.config, schemes, {}, {"total": 2.0 + k}, roles=ROLES, n_resamples=300,
                            seed=run.seed)
        RunDir(run.out_dir).path.mkdir(parents=True, exist_ok=True)
        (run.out_dir / "results.json").write_text(json.dumps(res))
        assert RunDir(run.out_dir).state(run.config) == "finished"


@pytest.fixture
def sampled_sweep(tmp_path):
    out = tmp_path / "sw"
    plan = plan_sweep(CONFIG, "0-1", [], out, TINY, sample=SPACE[:2], num_samples=2, search_seed=1)
    out.mkdir()
    (out / PLAN_FILE).write_text(dump_config(plan.to_dict()))
    _fake_finished(plan)
    summary = summarize(plan)
    write_summary(summary, out)
    write_runs_csv(plan)
    return plan, summary


def test_runs_csv_has_one_row_per_run_scheme_and_condition_with_the_runs_numbers(sampled_sweep):
    plan, _ = sampled_sweep
    with open(plan.out / RUNS_CSV, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["point", "game.lambda_f", "pgd.lr", *COLUMNS]
    assert len(rows) == len(plan.runs) * 3 * 2
    by_key = {(r["point"], int(r["seed"]), r["scheme"], r["condition"]): r for r in rows}
    for run in plan.runs:
        res = json.loads((run.out_dir / "results.json").read_text())
        for s, conds in res["schemes"].items():
            for c, e in conds.items():
                row = by_key[(run.point, run.seed, s, c)]
                assert float(row["mean"]) == e["mean"] and [float(row["ci_low"]), float(row["ci_high"])] == e["ci95"]
                assert int(row["n"]) == 24 and row["role"] == ROLES[s] and row["ci_method"] == "t"
                assert float(row["game.lambda_f"]) == run.values["game.lambda_f"]
                assert float(row["pgd.lr"]) == run.values["pgd.lr"]
                assert float(row["run_s"]) == res["timing_s"]["total"]
                if ROLES[s] == "baseline":
                    comp = res["comparisons"]["robust"][s][c]
                    assert row["robust_scheme"] == "robust"
                    assert float(row["improvement_pct"]) == comp["improvement_pct"]
                    assert [float(row["improvement_ci_low"]), float(row["improvement_ci_high"])] == \
                        comp["improvement_pct_ci95"]
                    assert float(row["t_p"]) == comp["t_p"] and float(row["wilcoxon_p"]) == comp["wilcoxon_p"]
                else:
                    assert row["improvement_pct"] == row["robust_scheme"] == ""


def test_load_sweep_gives_the_same_rows_typed_and_as_a_dataframe(sampled_sweep):
    from robustgame.analysis import load_sweep, load_sweep_frame

    plan, _ = sampled_sweep
    rows = load_sweep(plan.out)
    with open(plan.out / RUNS_CSV, newline="") as fh:
        on_disk = list(csv.DictReader(fh))
    assert len(rows) == len(on_disk)
    for got, text in zip(rows, on_disk):
        assert {k: ("" if v is None else repr(v) if isinstance(v, float) else str(v)) for k, v in got.items()} == text
    pd = pytest.importorskip("pandas")
    df = load_sweep_frame(plan.out)
    assert isinstance(df, pd.DataFrame) and len(df) == len(rows) and list(df.columns) == list(on_disk[0])
    ood = df[(df.condition == "ood") & (df.scheme == "robust")]
    assert ood.groupby("game.lambda_f")["mean"].mean().shape == (2,)
    with pytest.raises(ConfigError, match="not a sweep folder"):
        load_sweep(plan.runs[0].out_dir)


def test_the_summary_treats_sampled_points_like_grid_points(sampled_sweep):
    plan, summary = sampled_sweep
    assert summary["sample"] == plan.sample and summary["n_sampled"] == 2 and summary["search_seed"] == 1
    assert [p["values"] for p in summary["points"]] == plan.sampled
    for p in summary["points"]:
        assert p["n_seeds"] == 2 and math.isfinite(p["improvement_pct"]["random"]["ood"])
    md = format_summary(summary)
    assert "2 points × 2 seeds" in md and "`game.lambda_f` ~ loguniform(0.1, 10)" in md and "search seed 1" in md
    assert (plan.out / "sensitivity.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_show_prints_a_sweeps_summary(sampled_sweep, capsys):
    plan, summary = sampled_sweep
    assert main(["show", str(plan.out)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("## Sweep of tiny: 2 points × 2 seeds") and "Rests on 4 of 4 runs" in out
    assert main(["show", str(plan.out), "--compact"]) == 0
    compact = capsys.readouterr().out
    assert max(len(line) for line in compact.splitlines()) <= 120
    assert compact.count("| Robust vs Original |") == 2 * 2  # per point and condition
    assert main(["show", str(plan.out), "--condition", "ood", "--compact"]) == 0
    one = capsys.readouterr().out
    assert "| Robust vs Original | OoD |" in one and "| Robust vs Original | Original |" not in one
    assert main(["show", str(plan.out), "--condition", "odd"]) == 2
    assert "did you mean 'ood'?" in capsys.readouterr().err


# -- a real random search on Ray ------------------------------------------------------------------
def test_a_random_search_runs_on_ray_and_resumes_the_same_points(tmp_path):
    ray = pytest.importorskip("ray")
    out = tmp_path / "rs"
    ray.init(address="local", num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        args = ["sweep", str(CONFIG), *TINY, "--seeds", "0", "--sample", "game.lambda_f=loguniform:0.5,5",
                "--num-samples", "2", "--search-seed", "11", "--out", str(out)]
        assert main(args) == 0
        saved = json.loads(json.dumps(__import__("yaml").safe_load((out / PLAN_FILE).read_text())))
        assert saved["sampled"] == sample_points(parse_space(["game.lambda_f=loguniform:0.5,5"]), 2, 11)
        with open(out / RUNS_CSV, newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == 2 * 3 * 2
        assert sorted({float(r["game.lambda_f"]) for r in rows}) == sorted(p["game.lambda_f"] for p in saved["sampled"])
        for r in rows:
            res = json.loads((out / r["run_dir"] / "results.json").read_text())
            assert res["config"]["game"]["lambda_f"] == float(r["game.lambda_f"])
        assert main(["sweep", "--out", str(out)]) == 0  # resumed from sweep.yaml alone: nothing to run
        again = json.loads((out / "summary.json").read_text())
        assert again["this_invocation"]["ran"] == [] and again["n_finished"] == 2
    finally:
        ray.shutdown()
