"""The runner end to end on a tiny ARIMA configuration: outputs, results.json shape, resume, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from robustgame.cli import main
from robustgame.errors import ConfigError, RunFolderError
from robustgame.runner import OUTPUT_FILES, RunInterrupted, run_experiment
from robustgame.runner.build import Experiment
from robustgame.runner.schemes import build_scheme
from robustgame.schemes.rows import added_rows
from robustgame.keys import ADV_MASK

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SCHEMES = {"original", "data_added", "random", "robust", "robust_pgd", "oracle"}  # configs/arima_quick.yaml's
CONDITIONS = {"original", "ood", "adversarial", "attack", "real", "closed_loop", "closed_loop_ood", "noisier", "heavier_ma"}
BASELINES = {"original", "data_added", "random"}


@pytest.fixture(scope="module")
def finished(tmp_path_factory, tiny) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("run") / "tiny"
    return out, run_experiment(tiny(), out, progress=False)


def _finite(x) -> bool:
    return isinstance(x, float) and math.isfinite(x)


def test_every_output_file_exists_and_results_have_the_documented_shape(finished, tiny):
    out, results = finished
    for name in OUTPUT_FILES:
        assert (out / name).exists(), name
    assert sorted(p.name for p in (out / "models").iterdir()) == sorted(f"{s}.pt" for s in SCHEMES)
    for png in ("costs.png", "differences.png", "trajectories.png", "training.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk == results
    assert set(on_disk) == {"config", "schemes", "roles", "improvement_pct", "improvement_pct_ci95", "wilcoxon_p",
                            "comparisons", "headroom", "diagnostics", "labels", "selection", "environment", "timing_s",
                            "condition_reports"}
    # what the attack maximised and, per scheme, which member of its ensemble won each sample
    assert set(on_disk["condition_reports"]) == {"attack"}
    attack = on_disk["condition_reports"]["attack"]
    assert attack["objective"] == "reported" and set(attack["wins"]) == SCHEMES
    assert all(sum(w.values()) == 24 for w in attack["wins"].values())
    # every comparison has the test of means beside Wilcoxon
    comp = on_disk["comparisons"]["robust"]["original"]["ood"]
    assert {"mean_diff", "mean_diff_ci95", "t_p", "test", "improvement_pct_ci95"} <= set(comp)
    assert on_disk["improvement_pct_ci95"]["original"]["ood"] == comp["improvement_pct_ci95"]  # the headline's, beside
    r, o = (np.asarray(on_disk["schemes"][s]["ood"]["per_sample"]) for s in ("robust", "original"))
    assert comp["mean_diff"] == pytest.approx(float(np.mean(r - o)))
    assert on_disk["roles"] == {"original": "baseline", "data_added": "baseline", "random": "baseline",
                                "robust": "robust", "robust_pgd": "robust", "oracle": "reference"}
    assert on_disk["comparisons"]["robust"]["original"]["ood"]["wilcoxon_p"] == on_disk["wilcoxon_p"]["original"]["ood"]
    assert set(on_disk["schemes"]) == SCHEMES
    for scheme, conds in on_disk["schemes"].items():
        assert set(conds) == CONDITIONS
        for cond, entry in conds.items():
            assert set(entry) == {"mean", "ci95", "per_sample"}
            n = 24 if cond != "real" else len(on_disk["schemes"]["robust"]["real"]["per_sample"])
            assert len(entry["per_sample"]) == n and n > 0
            assert all(_finite(v) for v in entry["per_sample"])
            lo, hi = entry["ci95"]
            assert _finite(entry["mean"]) and lo <= entry["mean"] <= hi
            assert entry["mean"] == pytest.approx(float(np.mean(entry["per_sample"])))
    for table in ("improvement_pct", "wilcoxon_p"):
        assert set(on_disk[table]) == BASELINES
        for b, row in on_disk[table].items():
            assert set(row) == CONDITIONS and all(_finite(v) for v in row.values())
    assert all(0.0 < p <= 1.0 for row in on_disk["wilcoxon_p"].values() for p in row.values())
    # each game scheme reports its own equilibrium check; the fine-tuned ones have none
    assert set(on_disk["diagnostics"]) == {"robust", "robust_pgd"}
    assert all(isinstance(d, dict) and d for d in on_disk["diagnostics"].values())
    assert set(on_disk["labels"]) == {"schemes", "conditions"}
    assert set(on_disk["labels"]["schemes"]) == SCHEMES and set(on_disk["labels"]["conditions"]) == CONDITIONS
    assert on_disk["labels"]["schemes"]["robust"] == "Robust"
    assert on_disk["labels"]["conditions"]["adversarial"] == "Synthetic Adversarial"
    assert all(_finite(v) and v >= 0 for v in on_disk["timing_s"].values())
    assert on_disk["config"] == tiny().to_dict()
    table = (out / "table.md").read_text()
    assert "| **Robust** |" in table and "Synthetic Adversarial" in table and "p = " in table


def test_comparisons_are_recomputed_from_the_per_sample_costs(finished):
    from scipy.stats import wilcoxon

    _, results = finished
    s = results["schemes"]
    for b in ("original", "data_added", "random"):
        for c in CONDITIONS:
            r, base = np.array(s["robust"][c]["per_sample"]), np.array(s[b][c]["per_sample"])
            assert results["improvement_pct"][b][c] == pytest.approx(100 * (base.mean() - r.mean()) / abs(base.mean()))
            assert results["wilcoxon_p"][b][c] == pytest.approx(wilcoxon(r, base).pvalue)


def test_adversarial_condition_is_worse_for_the_clean_baseline_than_clean_data(finished):
    # the adversary θa* ascends 𝒥, so on the same test histories it should not lower Original's cost
    _, results = finished
    s = results["schemes"]["original"]
    assert s["adversarial"]["mean"] >= s["original"]["mean"] - 1e-6


def test_resume_gives_the_same_numbers_as_an_uninterrupted_run(finished, tmp_path, tiny):
    _, reference = finished
    out = tmp_path / "resumed"
    cfg = tiny()
    with pytest.raises(RunInterrupted):  # inside a fine-tuning phase
        run_experiment(cfg, out, progress=False, stop_after=("finetune_data_added", 1))
    with pytest.raises(RunInterrupted):  # inside the game
        run_experiment(None, out, resume=True, progress=False, stop_after=("robust", 2))
    with pytest.raises(RunInterrupted):  # at a phase boundary
        run_experiment(cfg, out, resume=True, progress=False, stop_after=("evaluate", -1))
    results = run_experiment(None, out, resume=True, progress=False)
    for scheme in SCHEMES:
        for cond in CONDITIONS:
            np.testing.assert_allclose(results["schemes"][scheme][cond]["per_sample"],
                                       reference["schemes"][scheme][cond]["per_sample"], rtol=1e-5, atol=1e-7)
    ref_game = torch.load(Path(finished[0]) / "checkpoints/latest.pt", weights_only=True)["logs"]["robust"]
    new_game = torch.load(out / "checkpoints/latest.pt", weights_only=True)["logs"]["robust"]
    np.testing.assert_allclose(new_game["game_cost"], ref_game["game_cost"], rtol=1e-5)
    assert "resuming" in (out / "run.log").read_text()


def test_resume_may_change_the_length_of_an_unfinished_game_only(tmp_path, tiny):
    out = tmp_path / "longer"
    cfg = tiny("schemes.run=[original, robust]", "equilibrium.enabled=false", "evaluation.conditions=[original, ood]")
    with pytest.raises(RunInterrupted):
        run_experiment(cfg, out, progress=False, stop_after=("robust", 2))
    with pytest.raises(ConfigError, match=r"cannot change game.lambda_f"):
        run_experiment(None, out, overrides=["game.lambda_f=3"], resume=True, progress=False)
    with pytest.raises(ConfigError, match=r"already ran 2 steps"):
        run_experiment(None, out, overrides=["game.iterations=1"], resume=True, progress=False)
    results = run_experiment(None, out, overrides=["game.iterations=6"], resume=True, progress=False)
    assert results["config"]["game"]["iterations"] == 6
    state = torch.load(out / "checkpoints/latest.pt", weights_only=True)
    assert len(state["logs"]["robust"]["game_cost"]) == 6
    assert "game.iterations: 4 -> 6" in (out / "run.log").read_text()
    with pytest.raises(ConfigError, match=r"phase 'robust' is already done"):
        run_experiment(None, out, overrides=["game.iterations=8"], resume=True, progress=False)


def test_a_cosine_schedule_refuses_a_new_length_mid_phase(tmp_path, tiny):
    # lr(t) = lr·½(1 + cos(π t / iterations)): a new length would make the learning rate jump
    out = tmp_path / "cosine"
    cfg = tiny("schemes.run=[original, robust_pgd]", "pgd.lr_schedule=cosine", "equilibrium.enabled=false",
               "evaluation.conditions=[original]", "evaluation.extra={}")
    with pytest.raises(RunInterrupted):
        run_experiment(cfg, out, progress=False, stop_after=("robust_pgd", 2))
    with pytest.raises(ConfigError, match=r"cannot change pgd.iterations while phase 'robust_pgd' is running with "
                                          r"pgd.lr_schedule=cosine.*pgd.iterations=4"):
        run_experiment(None, out, overrides=["pgd.iterations=6"], resume=True, progress=False)
    results = run_experiment(None, out, resume=True, progress=False)
    assert results["config"]["pgd"]["iterations"] == 4


def test_a_moving_average_resumes_from_its_checkpoint_exactly(tmp_path, tiny):
    # pgd.ema_decay: the average lives in the checkpoint (torch.load with weights_only=True), so a
    # run stopped inside robust_pgd keeps the same forecaster as one that was not; and the average
    # is what the scheme keeps, so the costs differ from a run without it
    cfg = tiny("schemes.run=[original, robust_pgd]", "pgd.ema_decay=0.5", "selection.data=null",
               "equilibrium.enabled=false", "evaluation.conditions=[original]", "evaluation.extra={}")
    whole = run_experiment(cfg, tmp_path / "whole", progress=False)
    with pytest.raises(RunInterrupted):
        run_experiment(cfg, tmp_path / "resumed", progress=False, stop_after=("robust_pgd", 2))
    with pytest.raises(ConfigError, match=r"cannot change pgd.ema_decay"):
        run_experiment(None, tmp_path / "resumed", overrides=["pgd.ema_decay=0.9"], resume=True, progress=False)
    resumed = run_experiment(None, tmp_path / "resumed", resume=True, progress=False)
    plain = run_experiment(tiny("schemes.run=[original, robust_pgd]", "selection.data=null", "equilibrium.enabled=false",
                                "evaluation.conditions=[original]", "evaluation.extra={}"),
                           tmp_path / "plain", progress=False)
    costs = {name: np.array(r["schemes"]["robust_pgd"]["original"]["per_sample"])
             for name, r in (("whole", whole), ("resumed", resumed), ("plain", plain))}
    np.testing.assert_array_equal(costs["resumed"], costs["whole"])
    assert not np.allclose(costs["plain"], costs["whole"], rtol=1e-4)


def _trained_boxes(monkeypatch) -> list[float]:
    """Record, for every outer step of robust_pgd, the largest |δ|/σ_H of the perturbed histories."""
    from robustgame import keys
    from robustgame.schemes import trainers

    seen: list[float] = []

    class Recording(trainers.InnerMaxTrainer):
        def __init__(self, game_cost, *args, **kwargs):
            super().__init__(game_cost, *args, **kwargs)
            adv = game_cost.adversary
            maximize = adv.maximize

            def recorded(cost_fn, td, **kwargs):
                history_adv = maximize(cost_fn, td, **kwargs)
                seen.append(float(adv.to_z(td.get(keys.HISTORY), history_adv).abs().max()))
                return history_adv
            adv.maximize = recorded

    monkeypatch.setattr(trainers, "InnerMaxTrainer", Recording)
    return seen


def test_pgd_bound_is_the_box_robust_pgd_trains_in_and_nothing_else(tmp_path, tiny, monkeypatch):
    # pgd.bound = the threat model's bound is the same run as pgd.bound = null, bit for bit; a box
    # three times as wide is searched to its edge in training (beyond the threat model's box),
    # changes robust_pgd's forecaster and nothing else: the baselines and the attack condition
    # (the threat model, 0.05 sigma_H) are untouched. The attack's transfer member re-scores on each
    # scheme what was found against the others, so it is left out here: with it, Original's attacked
    # cost may move where robust_pgd's worst case transfers (by design, design §7.1)
    base = ["schemes.run=[original, robust_pgd]", "equilibrium.enabled=false",
            "evaluation.conditions=[original, attack]", "evaluation.extra={}",
            "attack.members=[sign, l2, random_search]"]
    bound = tiny().adversary.args["bound"]
    seen = _trained_boxes(monkeypatch)
    default = run_experiment(tiny(*base), tmp_path / "default", progress=False)
    assert 0.9 * bound < max(seen) <= bound * (1 + 1e-5)
    same = run_experiment(tiny(*base, f"pgd.bound={bound}"), tmp_path / "same", progress=False)
    seen.clear()
    wide = run_experiment(tiny(*base, f"pgd.bound={3 * bound}"), tmp_path / "wide", progress=False)
    assert 2.7 * bound < max(seen) <= 3 * bound * (1 + 1e-5)

    def costs(r, scheme, cond):
        return np.array(r["schemes"][scheme][cond]["per_sample"])

    for cond in ("original", "attack"):
        np.testing.assert_array_equal(costs(same, "robust_pgd", cond), costs(default, "robust_pgd", cond))
        np.testing.assert_array_equal(costs(wide, "original", cond), costs(default, "original", cond))
    assert not np.allclose(costs(wide, "robust_pgd", "original"), costs(default, "robust_pgd", "original"), rtol=1e-4)


@pytest.mark.parametrize("value, match", [("0", r"pgd.bound must be > 0"), ("[]", r"got an empty list"),
                                          ("[0.1, 0.2]", r"one entry per attacked channel \(1\), got 2")])
def test_a_bad_pgd_bound_is_a_named_error_before_anything_runs(tmp_path, tiny, value, match):
    with pytest.raises(ConfigError, match=match):
        run_experiment(tiny(f"pgd.bound={value}"), tmp_path / "bad", progress=False)
    assert not (tmp_path / "bad" / "results.json").exists()


def test_a_directory_with_a_run_is_not_overwritten_and_resume_checks_the_config(finished, tiny):
    out, _ = finished
    with pytest.raises(RunFolderError, match="already holds a run"):
        run_experiment(tiny(), out, progress=False)
    with pytest.raises(ConfigError, match=r"differs .*game.iterations"):
        run_experiment(tiny("game.iterations=9"), out, resume=True, progress=False)


def test_scheme_training_sets_have_the_same_number_of_added_examples(tiny):
    cfg = tiny()
    exp = Experiment.build(cfg, ("train", "extra"))
    data = exp.data
    n = data.splits["train"].batch_size[0]
    sets = {s: build_scheme(cfg, s).training_set(exp) for s in SCHEMES - {"oracle"} | {"robust_pgd_added"}}
    assert sets["original"].batch_size[0] == n
    assert {sets[s].batch_size[0] for s in ("data_added", "random", "robust")} == {2 * n}
    for s in ("data_added", "random", "robust"):  # the originals come first, unchanged
        torch.testing.assert_close(sets[s]["history"][:n], data.splits["train"]["history"])
    # Random's noisy copies and Robust's adversarial rows are the same training rows
    torch.testing.assert_close(sets["random"]["future"][n:], sets["robust"]["future"][n:])
    assert not torch.equal(sets["random"]["history"][n:], sets["robust"]["history"][n:])
    idx = added_rows(n, n, 0)
    assert sorted(idx.tolist()) == list(range(n))
    assert sets["robust"][ADV_MASK].tolist() == [False] * n + [True] * n
    # robust_pgd_added attacks Data Added's fresh rows: the same rows as Data Added, flagged
    for k in ("history", "future", "x0"):
        torch.testing.assert_close(sets["robust_pgd_added"][k], sets["data_added"][k])
    torch.testing.assert_close(sets["robust_pgd_added"]["history"][n:], data.splits["extra"]["history"][:n])
    assert sets["robust_pgd_added"][ADV_MASK].tolist() == [False] * n + [True] * n
    # Random's noise is unit-variance in normalised units
    z = (sets["random"]["history"][n:] - sets["robust"]["history"][n:]) / data.normalizer.history_std
    assert 0.8 < float(z.std()) < 1.2


def test_cli_run_show_list_and_errors(finished, tmp_path, capsys):
    out, _ = finished
    assert main(["show", str(out)]) == 0
    assert "| **Robust** |" in capsys.readouterr().out
    assert main(["list"]) == 0
    listing = capsys.readouterr().out
    assert "forecaster: " in listing and "mlp" in listing and "solver: " in listing
    assert main(["run", str(CONFIGS / "arima_quick.yaml"), "game.iteratons=2", "--out", str(tmp_path / "x")]) == 2
    assert "did you mean 'iterations'" in capsys.readouterr().err
    assert main(["run", str(CONFIGS / "arima_quick.yaml"), "controller.name=mpc_natve", "--out", str(tmp_path / "y")]) == 2
    assert "Did you mean 'mpc_native'" in capsys.readouterr().err
    assert main(["show", str(tmp_path / "nothing")]) == 2
    # --resume DIR on a finished run rewrites its outputs from the checkpoint and prints the table
    before = json.loads((out / "results.json").read_text())
    assert main(["run", "--resume", str(out), "--no-progress"]) == 0
    assert "| **Robust** |" in capsys.readouterr().out
    assert json.loads((out / "results.json").read_text())["schemes"] == before["schemes"]
    assert main(["run", "--out", str(tmp_path / "z")]) == 2  # neither a config nor --resume
    # `--resume key=value` is an override of the saved configuration, not a directory
    assert main(["run", "--out", str(out), "--resume", "game.iterations=9", "--no-progress"]) == 2
    assert "phase 'robust' is already done" in capsys.readouterr().err


def test_the_resumable_settings_are_the_drivers_and_each_schemes_own(tiny):
    """What a resumed run may change: the driver's settings (RESUMABLE) and the keys each scheme
    of the run declares resumable in its own section, mapped to the schemes whose phase they
    affect; a scheme not in the run adds none."""
    from robustgame.runner.experiment import RESUMABLE, resumable_settings

    allowed = resumable_settings(tiny())
    assert set(RESUMABLE) <= set(allowed) and all(allowed[k] == [] for k in RESUMABLE)
    assert RESUMABLE["equilibrium.enabled"] == "diagnostics" and RESUMABLE["checkpoint.every_s"] is None
    by_scheme = {k: sorted(s.name for s in v) for k, v in allowed.items() if v}
    assert by_scheme == {"game.iterations": ["robust"], "game.tol": ["robust"], "game.min_iterations": ["robust"],
                         "pgd.iterations": ["robust_pgd"]}
    both = resumable_settings(tiny("schemes.run=[original, robust_pgd, robust_pgd_added]",
                                   "evaluation.conditions=[original]"))
    assert sorted(s.name for s in both["pgd.iterations"]) == ["robust_pgd", "robust_pgd_added"]  # one shared section
    assert "game.iterations" not in both
