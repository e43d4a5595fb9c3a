"""
Your own series
===============

The ``arrays`` dataset reads your data: a CSV file with one column per series channel (one
row per time step, oldest first), or an ``.npz`` file of ready ``history``/``future``/``x0``
windows. Everything else, the four schemes, the game, the statistics and the figures, is the
same as for the paper's data.

From the command line this is (see :doc:`/howto/own_data`)::

    robustgame run own_data --out runs/mine dataset.path=load.csv dataset.columns=[load]

Here the same runs through the Python API on a made-up hourly "load" of three sites, at a
small size so that it takes seconds; the numbers are therefore noisy.
"""

import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from robustgame import make
from robustgame.cli import resolve_config
from robustgame.configuration.loader import load_config
from robustgame.runner.experiment import run_experiment
from robustgame.results.report import format_table

TINY = os.environ.get("ROBUSTGAME_EXAMPLE_SIZE") == "tiny"

# %%
# A CSV file of your own
# ----------------------
# Three sites, 600 hours each: a daily cycle, a slow drift and noise. The ``site`` column
# tells the dataset which rows form one series, so no window mixes two sites. Any CSV with a
# header row works the same way.
rng = np.random.default_rng(0)
hours = 200 if TINY else 600
rows = ["site,hour,load"]
for site, level in (("north", 10.0), ("south", 14.0), ("east", 8.0)):
    t = np.arange(hours)
    load = level + np.sin(2 * np.pi * t / 24) + 0.002 * t + 0.15 * rng.standard_normal(hours)
    rows += [f"{site},{h},{v:.4f}" for h, v in zip(t, load)]
work = Path(tempfile.mkdtemp(prefix="robustgame-own-"))
csv_path = work / "load.csv"
csv_path.write_text("\n".join(rows) + "\n")
print(csv_path.read_text().splitlines()[:3])

# %%
# The dataset
# -----------
# Each site's series is cut in time order into a ``train``, ``extra`` (the Data Added
# scheme's fresh windows) and ``test`` segment, 40/40/20 % by default, and each segment into
# windows of ``history_len + horizon`` hours. ``x0``, the controller's initial state, is the
# last observed load.
ds = make("dataset", "arrays", path=str(csv_path), columns=["load"], group_column="site",
          history_len=24, horizon=12, stride=2 if TINY else 1)
for split in ds.split_names:
    td = ds.split(split)
    print(f"{split:>5}: history {list(td['history'].shape)}, future {list(td['future'].shape)}, "
          f"x0 {list(td['x0'].shape)}")
print(ds.normalizer)

# %%
# The configuration
# -----------------
# The shipped template ``own_data`` (``robustgame config own_data`` prints every key with its
# default) names the ``arrays`` dataset, an MLP forecaster and adversary, the ``mpc_native``
# controller tracking the forecast, and the paper's alternating Adam. The overrides here make
# it small.
overrides = [f"dataset.path={csv_path}", "dataset.columns=[load]", "dataset.group_column=site",
             "forecaster.hidden_size=16", "adversary.hidden_size=16", "equilibrium.n_samples=64"]
if TINY:
    overrides += ["dataset.stride=2", "pretrain.epochs=3", "finetune.epochs=2", "game.iterations=3",
                  "equilibrium.enabled=false"]
else:
    overrides += ["pretrain.epochs=60", "finetune.epochs=20", "game.iterations=60"]
cfg = load_config(resolve_config("own_data"), overrides)

# %%
# Train and evaluate
# ------------------
# The four schemes on the test windows, clean and under the final adversary; ``results.json``,
# ``table.md`` and the figures go into the output folder.
out_dir = work / "run"
results = run_experiment(cfg, out_dir, progress=False)
print(format_table(results))

# %%
# The per-sample costs
# --------------------
# ``costs.png``: a box per scheme and test condition (median, quartiles, outliers; the
# diamond is the mean the table reports).
image = plt.imread(out_dir / "costs.png")
fig, ax = plt.subplots(figsize=(8, 8 * image.shape[0] / image.shape[1]))
ax.imshow(image)
ax.axis("off")
fig.tight_layout()
plt.show()
