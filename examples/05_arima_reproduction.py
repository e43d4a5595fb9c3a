"""
A quick ARIMA reproduction
==========================

The runner carries out the paper's whole procedure from one configuration: pre-train a
forecaster with MSE, train the paper's four schemes (Original, Data Added, Random, Robust) and
Robust (PGD), the forecaster trained against a per-sample inner maximisation, with the same
number of added examples; evaluate each on the Original, OoD, Synthetic Adversarial and fresh
attack test sets; compare both robust schemes with each baseline (improvement of the mean and a
paired Wilcoxon signed-rank test), and check the equilibria they reached.

``robustgame run configs/arima_quick.yaml --out runs/arima_quick`` does this from the command
line (``make demo``). Here the same happens through the Python API, at a much smaller size so
that it runs in a minute; the numbers are therefore noisy (the paper-sized results are on
the reproduction page).
"""

import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from scipy import stats

import robustgame
from robustgame.configuration.loader import load_config
from robustgame.runner.experiment import run_experiment
from robustgame.results.report import format_table

TINY = os.environ.get("ROBUSTGAME_EXAMPLE_SIZE") == "tiny"

# %%
# The configuration
# -----------------
# ``configs/arima_quick.yaml`` names every component (``mlp`` forecaster and adversary,
# ``mpc_native`` controller, ``alternating_adam`` solver) and every setting; any key can be
# overridden with ``key.sub=value``, on the command line as here. A misspelt key or name is
# an error that suggests the right one.
CONFIG = Path(robustgame.__file__).resolve().parents[1] / "configs" / "arima_quick.yaml"
if TINY:
    overrides = ["dataset.n_train=32", "dataset.n_test=16", "dataset.n_ood=16", "dataset.n_extra=32",
                 "forecaster.hidden_size=8", "adversary.hidden_size=8", "pretrain.epochs=3",
                 "finetune.epochs=2", "game.iterations=3", "pgd.iterations=3", "attack.steps=5",
                 "attack.restarts=1", "equilibrium.enabled=false", "selection.data=null"]
else:
    overrides = ["dataset.n_train=256", "dataset.n_test=128", "dataset.n_ood=128", "dataset.n_extra=256",
                 "forecaster.hidden_size=32", "adversary.hidden_size=32", "pretrain.epochs=60",
                 "finetune.epochs=20", "game.iterations=60", "pgd.iterations=60", "attack.steps=20",
                 "equilibrium.n_samples=64", "selection.data={split: extra, dataset: {seed: 1000, n_extra: 64}}"]
overrides += ["schemes.run=[original, data_added, random, robust, robust_pgd]", "real=null",
              "evaluation.conditions=[original, ood, adversarial, attack]", "evaluation.extra={}"]
cfg = load_config(CONFIG, overrides)
print(f"{cfg.name}: {cfg.dataset.name} {cfg.dataset.args}")
print(f"forecaster {cfg.forecaster.name}, adversary {cfg.adversary.name}, controller {cfg.controller.name}, "
      f"solver {cfg.solver.name}; λf = {cfg.game.lambda_f}, λa = {cfg.game.lambda_a}, "
      f"{cfg.game.iterations} game iterations")

# %%
# Run it
# ------
# :func:`~robustgame.runner.experiment.run_experiment` writes everything into the output
# directory (``results.json``, ``table.md``, the figures, a log and checkpoints) and returns
# the contents of ``results.json``. An interrupted run continues with ``resume=True``
# (``robustgame run --resume DIR``) and ends with the same numbers.
out_dir = Path(tempfile.mkdtemp(prefix="robustgame-arima-"))
results = run_experiment(cfg, out_dir, progress=False)
print(sorted(p.name for p in out_dir.iterdir()))

# %%
# The table
# ---------
# ``table.md`` (also ``robustgame show DIR``): the mean per-sample overall cost per scheme and
# test condition with 95 % confidence intervals, then Robust against each baseline.
print(format_table(results))

# %%
# Reading ``results.json``
# ------------------------
# ``results["schemes"][SCHEME][CONDITION]`` holds ``mean``, ``ci95`` and ``per_sample``; the
# comparisons are in ``improvement_pct`` and ``wilcoxon_p``. The per-sample costs are paired
# (the same test examples for every scheme), so any other test can be run on them, e.g.
# the Wilcoxon test of Robust against Random on OoD again, with scipy directly:
schemes = results["schemes"]
robust_ood = np.array(schemes["robust"]["ood"]["per_sample"])
random_ood = np.array(schemes["random"]["ood"]["per_sample"])
p_scipy = stats.wilcoxon(robust_ood, random_ood).pvalue
print(f"Robust vs Random on OoD: {results['improvement_pct']['random']['ood']:+.2f} %, "
      f"p = {results['wilcoxon_p']['random']['ood']:.3g} (scipy again: {p_scipy:.3g})")
pgd = results["comparisons"]["robust_pgd"]
print("Robust (PGD) vs each baseline under the fresh attack: "
      + ", ".join(f"{b} {pgd[b]['attack']['improvement_pct']:+.1f} % (p = {pgd[b]['attack']['wilcoxon_p']:.2g})"
                  for b in pgd))

# %%
# The figure of the paper's Fig. 3
# --------------------------------
# The runner draws it as ``costs.png``; drawn here again from ``results.json``.
conditions = list(schemes["robust"])
fig, ax = plt.subplots(figsize=(8, 3.6))
width = 0.8 / len(schemes)
for k, (scheme, row) in enumerate(schemes.items()):
    means = np.array([row[c]["mean"] for c in conditions])
    lo = means - np.array([row[c]["ci95"][0] for c in conditions])
    hi = np.array([row[c]["ci95"][1] for c in conditions]) - means
    offset = (k - (len(schemes) - 1) / 2) * width
    ax.bar(np.arange(len(conditions)) + offset, means, width, yerr=[lo, hi], capsize=3, label=scheme)
ax.set_xticks(range(len(conditions)), conditions)
ax.set(ylabel="mean overall cost", yscale="log", title="cost per scheme and test condition (95 % CI)")
ax.legend(fontsize=8)
fig.tight_layout()
plt.show()

# %%
# Forecasts on OoD examples
# -------------------------
# ``trajectories.png`` (the paper's Fig. 4): each scheme's forecast against the truth on a
# few OoD series, with their control costs.
image = plt.imread(out_dir / "trajectories.png")
fig, ax = plt.subplots(figsize=(12, 12 * image.shape[0] / image.shape[1]))
ax.imshow(image)
ax.axis("off")
fig.tight_layout()
plt.show()

# %%
# What training changed: the history gains
# ----------------------------------------
# :func:`~robustgame.forecasters.gains.history_gains` differentiates each forecaster's
# forecast (its mean over the first 5 steps) by every history value. The mean weights per
# history step show where each scheme looks; ``l1`` (their absolute sum) is the most a box
# perturbation of one unit per step can move the forecast, ``l2`` how far independent noise of
# unit std moves it. ``robustgame gains DIR --split ood`` prints the same table for a run (the
# reproduction page reads it over ten paper-sized seeds).
from robustgame.forecasters.gains import history_gains  # noqa: E402

run = robustgame.load_run(out_dir)
ood_history = run.dataset().split("ood")["history"]
fig, ax = plt.subplots(figsize=(8, 3.2))
for scheme in ("original", "random", "robust_pgd"):
    g = history_gains(run.forecaster(scheme), ood_history, lead=5, recent=5)
    m = g.means()
    print(f"{scheme:11s} total {m['total']:.3f}  recent {m['recent']:.3f}  l1 {m['l1']:.3f}  l2 {m['l2']:.3f}")
    ax.plot(np.arange(-ood_history.shape[1] + 1, 1), g.weights.mean(0).numpy(), marker=".", label=scheme)
ax.axhline(0.0, color="0.6", lw=0.8)
ax.set(xlabel="history step (0 = the newest)", ylabel="d forecast / d history",
       title="mean weight of each history value in the 5-step forecast (OoD series)")
ax.legend(fontsize=8)
fig.tight_layout()
plt.show()
