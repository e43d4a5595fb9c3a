"""What a game scheme keeps is the iterate model selection chose, not its last one.

A scheme that kept its last iterate would still train, evaluate and report like one that keeps
the selected iterate; only comparing the saved forecaster with what selection recorded tells
them apart. Here the saved ``models/robust_pgd.pt`` is re-scored with the validation score the
scheme selects with, and a run without selection (the same training, step for step) gives the
last iterate to compare with.
"""

from __future__ import annotations

import math

import pytest
import torch

from robustgame.analysis import load_forecaster, load_run
from robustgame.runner import run_experiment
from robustgame.runner.build import Experiment
from robustgame.schemes.game_training import validation_score

#: robust_pgd for 10 outer steps from a well pre-trained forecaster at a learning rate high
#: enough that the iterates overshoot, so that the best one on validation is not the last (seed
#: 0: step 2 of 10, scoring less than half the last); every step is scored (the last one too)
COMMON = ("schemes.run=[original, robust_pgd]", "pretrain.epochs=100", "pretrain.lr=0.01",
          "pgd.iterations=10", "pgd.lr=0.01", "pgd.steps=3",
          "evaluation.conditions=[original]", "evaluation.extra={}", "equilibrium.enabled=false")
SELECTION = ("selection.data={split: extra, dataset: {seed: 1000, n_extra: 48}}", "selection.every=1",
             "selection.attack_steps=2", "selection.patience=null")


@pytest.fixture(scope="module")
def runs(tmp_path_factory, tiny):
    root = tmp_path_factory.mktemp("selection")
    selected = run_experiment(tiny(*COMMON, *SELECTION), root / "selected", progress=False)
    last = run_experiment(tiny(*COMMON, "selection.data=null"), root / "last", progress=False)
    return root, selected, last


def _score(out, path):
    """The validation score of the forecaster in file ``path``, as the scheme computes it, with
    the selected run's configuration (its validation data and attack seed)."""
    run = load_run(out)
    exp = Experiment.build(run.config, ("train",))
    score = validation_score(exp, "robust_pgd")
    assert score is not None
    return score(load_forecaster(path).to(dtype=next(run.forecaster("robust_pgd").parameters()).dtype))


def _weights(path) -> dict[str, torch.Tensor]:
    return torch.load(path, weights_only=True)["state_dict"]


def test_the_saved_forecaster_is_the_iterate_selection_chose(runs):
    root, selected, last = runs
    sel = selected["selection"]["robust_pgd"]
    history = sel["history"]
    steps = [int(h[0]) for h in history]
    assert len(steps) >= 10 and steps[-1] == max(steps), history  # every step scored, the last one too
    assert sel["best_score"] == pytest.approx(min(h[1] for h in history), rel=0, abs=0)
    assert sel["best_step"] == steps[[h[1] for h in history].index(sel["best_score"])]
    # the configuration is one where the best iterate is not the last: otherwise nothing is tested
    assert sel["best_step"] != steps[-1], f"selection chose the last iterate ({history}); make the iterates noisier"

    kept = root / "selected" / "models" / "robust_pgd.pt"
    # the saved forecaster scores what selection recorded for the best iterate
    assert _score(root / "selected", kept) == pytest.approx(sel["best_score"], rel=1e-5, abs=1e-7)

    # without selection the same training keeps its last iterate: the same scores step for step
    # (the check at the last step is that iterate's score), and different weights from the kept one
    final = root / "last" / "models" / "robust_pgd.pt"
    last_score = _score(root / "selected", final)
    assert last_score == pytest.approx(history[-1][1], rel=1e-5, abs=1e-7)
    assert last_score > sel["best_score"] + 1e-6
    a, b = _weights(kept), _weights(final)
    assert a.keys() == b.keys()
    assert any(not torch.equal(a[k], b[k]) for k in a), "the kept forecaster is the last iterate"
    # and the reported costs are the kept forecaster's, not the last iterate's
    assert selected["schemes"]["robust_pgd"]["original"]["per_sample"] != last["schemes"]["robust_pgd"]["original"][
        "per_sample"]
    # the baseline is trained alike in both runs: selection changes nothing else
    assert selected["schemes"]["original"]["original"]["per_sample"] == last["schemes"]["original"]["original"][
        "per_sample"]
    assert math.isfinite(sel["best_score"])
