"""
Register a custom forecaster and train it robustly
==================================================

A new component is a class with a ``@register`` decorator; from then on configurations and
:func:`~robustgame.registry.make` can name it. This example adds a linear autoregressive forecaster,
pre-trains it with MSE, and then trains it *robustly*: a forecaster–adversary game on 𝒥
with the paper's solver, alternating Adam.
"""

import copy
import os

import matplotlib.pyplot as plt
import torch
from torch import nn

import robustgame as rg
from robustgame import keys
from robustgame.forecasters.base import ForecasterBase

torch.manual_seed(0)
TINY = os.environ.get("ROBUSTGAME_EXAMPLE_SIZE") == "tiny"
N = 32 if TINY else 128
PRETRAIN_STEPS = 30 if TINY else 400
GAME_STEPS = 4 if TINY else 60

# %%
# The forecaster
# --------------
# :class:`~robustgame.forecasters.base.ForecasterBase` does the shared work: the TensorDict
# keys (``history`` in, ``forecast`` out), shape and NaN checks, and the normalisation with
# the dataset's statistics. A subclass builds its network and implements ``_forecast`` on
# *normalised* tensors, ``[N, H, p] -> [N, F, q]``. Keyword arguments it does not use itself
# (statistics, keys) go to the base class. (``override=True`` only lets this script run
# twice in one session; a library would leave it out and get an error on a name clash.)


@rg.register("forecaster", "linear_ar", override=True)
class LinearForecaster(ForecasterBase):
    """All F future steps as one linear map of the flattened (normalised) history."""

    def __init__(self, history_len, in_channels, horizon, out_channels, **kwargs):
        super().__init__(history_len, in_channels, horizon, out_channels, **kwargs)
        self.linear = nn.Linear(history_len * in_channels, horizon * out_channels)

    def _forecast(self, history):
        return self.linear(history.flatten(1)).reshape(-1, self.horizon, self.out_channels)


print("forecasters:", rg.available("forecaster"))

# %%
# Data, players and the game
# --------------------------
# The same pieces as in :ref:`sphx_glr_auto_examples_01_compose_by_name.py`, except that the
# forecaster is now ours, made by name, and the adversary's perturbation is bounded: each
# perturbed value moves by less than 0.05 training standard deviations (about one OoD
# innovation), as in ``configs/arima.yaml``. Without a bound, the adversary's best response
# here is unbounded and the game diverges (see :doc:`/concepts`).
data = rg.make("dataset", "arima", seed=0, n_train=N, n_test=N, n_ood=N, n_extra=N)
info, stats = data.info, data.normalizer.as_kwargs()
train, ood = data.split("train"), data.split("ood")
forecaster = rg.make("forecaster", "linear_ar", history_len=info.history_len, in_channels=info.in_channels,
                     horizon=info.horizon, out_channels=info.out_channels, **stats)
adversary = rg.make("adversary", "mlp", history_len=info.history_len, in_channels=info.in_channels,
                    hidden_size=32, bound=0.05, history_mean=stats["history_mean"], history_std=stats["history_std"])
controller = rg.make("controller", "mpc_native", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]],
                     horizon=info.horizon, u_min=-1.0, u_max=1.0)
scales = dict(history_scale=stats["history_std"], future_scale=stats["future_std"])

# %%
# Pre-training with MSE
# ---------------------
# Every scheme of the paper starts from a forecaster pre-trained with MSE on the original
# training set (errors in units of the training futures' std).
future_std = torch.tensor(stats["future_std"])
optimizer = torch.optim.Adam(forecaster.parameters(), lr=1e-2)
mse_log = []
for _ in range(PRETRAIN_STEPS):
    err = (forecaster.predict(train[keys.HISTORY]) - train[keys.FUTURE]) / future_std
    loss = err.pow(2).mean()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    mse_log.append(loss.item())
print(f"MSE: {mse_log[0]:.3f} -> {mse_log[-1]:.4f}")
pretrained = copy.deepcopy(forecaster)

# %%
# The game
# --------
# As in the paper's Robust scheme, the game is played on the original training set plus
# copies of its histories that the adversary may perturb (the same number of added examples
# as a Data Added or Random baseline gets); the original rows stay clean.
# :class:`~robustgame.costs.GameCost` applies the adversary only to the rows flagged in
# ``adv_mask`` (the others keep their clean history and pay no penalty). The truth's plan depends on neither player, so its cost is
# computed once and stored under ``("game", "control_true_plan")``, where
# :class:`~robustgame.costs.GameCost` reuses it.

robust_set = torch.cat([train, train.clone()])
robust_set[keys.ADV_MASK] = torch.arange(2 * N) >= N
with torch.no_grad():
    _, u_true = controller.solve(robust_set[keys.X0], robust_set[keys.FUTURE])
    robust_set[keys.COST_TRUE_PLAN] = controller.control_cost(u_true, robust_set[keys.X0], robust_set[keys.FUTURE])
game = rg.GameCost(forecaster, adversary, controller, lambda_f=2.0, lambda_a=2.0, **scales)

# %%
# The forecaster minimises 𝒥, the adversary maximises it. A solver is used like a torch
# optimizer, except that its closure only *evaluates* 𝒥; the solver differentiates it itself.
solver = rg.make("solver", "alternating_adam", min_params=forecaster, max_params=adversary,
                 lr_min=1e-3, lr_max=1e-3)
game_log = []
for _ in range(GAME_STEPS):
    game_log.append(solver.step(lambda: game(robust_set)[keys.LOSS_GAME]))
print(f"𝒥: {game_log[0]['game_cost']:.3f} -> {game_log[-1]['game_cost']:.3f} after {len(game_log)} steps")

fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 3.4))
ax0.semilogy(mse_log)
ax0.set(xlabel="Adam step", ylabel="MSE (normalised)", title="pre-training")
ax1.plot([r["game_cost"] for r in game_log], label=r"$\mathcal{J}$")
ax1.plot([r["grad_norm_min"] for r in game_log], label=r"$\|\nabla_{\theta_f}\mathcal{J}\|$")
ax1.plot([r["grad_norm_max"] for r in game_log], label=r"$\|\nabla_{\theta_a}\mathcal{J}\|$")
ax1.set(xlabel="solver step", title="the game (alternating Adam)")
ax1.legend()
fig.tight_layout()
plt.show()

# %%
# Clean and attacked costs
# ------------------------
# The per-sample cost of a forecaster on a test set is 𝒥 without an adversary (so without
# the perturbation term). On the OoD set (five times noisier series), and on the OoD set
# perturbed by the final adversary θa*:


@torch.no_grad()
def mean_cost(model, td, attacker=None):
    return rg.GameCost(model, attacker, controller, lambda_f=2.0, lambda_a=0.0, **scales)(td)[keys.LOSS_GAME].item()


costs = {
    name: {"ood": mean_cost(model, ood), "ood + adversary": mean_cost(model, ood, adversary)}
    for name, model in (("pre-trained (MSE)", pretrained), ("robust", forecaster))
}
for name, c in costs.items():
    print(f"{name:18s} " + "   ".join(f"{k}: {v:8.3f}" for k, v in c.items()))

# %%
# Against the adversary it was trained with, the robust forecaster does better than the
# pre-trained one; on clean inputs it gives up some of the pre-trained forecaster's accuracy
# (a linear model fitted almost exactly to clean data has little left to gain there). The
# paper's comparison is against baselines that get the same number of added examples, on
# several test conditions, with confidence intervals and Wilcoxon tests: that is the
# runner's job (:ref:`sphx_glr_auto_examples_05_arima_reproduction.py`).
