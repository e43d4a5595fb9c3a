"""
Compose components by name and compute the game cost
=====================================================

Every piece of robustgame — dataset, forecaster, adversary, controller, solver — is
registered under a name and built with :func:`~robustgame.registry.make`. A configuration file does
exactly what this script does: it names components and gives their arguments.

Here we build the paper's ARIMA setting from names, then evaluate the game cost

.. math::

   \\mathcal{J}(\\theta_f, \\theta_a) = J^C(\\hat u; x_0, s_F) - J^C(u; x_0, s_F)
   + \\lambda_f \\|s_F - \\hat s_F\\|^2 - \\lambda_a \\|s_H - s_H^{adv}\\|^2

on a batch with :class:`~robustgame.costs.GameCost`, and look at each of its terms.
"""

import os

import matplotlib.pyplot as plt
import torch

import robustgame as rg
from robustgame import keys

torch.manual_seed(0)
# the test suite runs every example at a tiny size (tests/test_examples.py)
N = 16 if os.environ.get("ROBUSTGAME_EXAMPLE_SIZE") == "tiny" else 256

# %%
# What is registered
# ------------------
# ``available()`` lists the names of every kind (installed plugins included).
for kind, names in rg.available().items():
    print(f"{kind:11s} {', '.join(names)}")

# %%
# The data
# --------
# An ARMA(1,1) series per sample, ``s_{t+1} = μ + α s_t + β w_{t-1} + w_t``. A split is a
# TensorDict with ``batch_size=[N]``: ``history`` ``[N, H, p]``, ``future`` ``[N, F, q]`` and the
# controller's initial state ``x0`` ``[N, n]``.
data = rg.make("dataset", "arima", seed=0, n_train=N, n_test=N, n_ood=N, n_extra=N)
info = data.info
batch = data.split("train")
print(batch)
print(info)

# %%
# The players and the controller
# ------------------------------
# Forecaster and adversary take the dataset's sizes and per-channel statistics (they
# normalise internally; data outside them stays in physical units). The controller solves
# ``min Σ (x_t − r_t)² + u_t²`` subject to ``x_{t+1} = x_t − u_t`` and ``|u_t| ≤ 1``, as in
# ``configs/arima.yaml``: the forecast (or the truth) is the reference ``r`` it tracks.
stats = data.normalizer.as_kwargs()
forecaster = rg.make(
    "forecaster", "mlp", history_len=info.history_len, in_channels=info.in_channels,
    horizon=info.horizon, out_channels=info.out_channels, hidden_size=32, **stats,
)
adversary = rg.make(
    "adversary", "mlp", history_len=info.history_len, in_channels=info.in_channels,
    channel_mask=info.adversary_channels, history_mean=stats["history_mean"], history_std=stats["history_std"],
)
controller = rg.make(
    "controller", "mpc_native", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=info.horizon,
    u_min=-1.0, u_max=1.0,
)
print(controller)

# %%
# The game cost
# -------------
# :class:`~robustgame.costs.GameCost` runs adversary → forecaster → controller (twice: on the
# forecast and on the truth) and writes every term under its own key. Per-sample terms are
# sums over time and channels, shape ``[N]``; the scalar 𝒥 is their batch mean. The norms are
# taken in units of the training data's standard deviation, as the runner does.
game = rg.GameCost(
    forecaster, adversary, controller, lambda_f=2.0, lambda_a=2.0,
    history_scale=stats["history_std"], future_scale=stats["future_std"],
)
out = game(batch)
J = out[keys.LOSS_GAME].item()
terms = {
    "regret  J^C(û) − J^C(u)": out[keys.REGRET],
    "λf ‖s_F − ŝ_F‖²": out[keys.FORECAST_PENALTY],
    "−λa ‖s_H − s_H^adv‖²": out[keys.PERTURBATION_PENALTY],
}
for name, value in terms.items():
    print(f"{name:26s} mean {value.mean().item():10.4f}")
print(f"𝒥 = {J:.4f}")

# %%
# The regret is never negative (up to solver tolerance): the plan made on the truth is the
# best plan there is. The untrained adversary starts with no perturbation at all, so the
# last term is exactly zero here; training it (example 02) makes it negative.
assert out[keys.REGRET].min().item() > -1e-6
assert out[keys.PERTURBATION_PENALTY].abs().max().item() == 0.0

# %%
# What the controller did
# -----------------------
# For one series: the history, the true future and the (untrained) forecast, and the states
# the controller plans from ``x0 = 1`` on each of them.
with torch.no_grad():
    x_hat, _ = controller.solve(batch[keys.X0], out[keys.FORECAST])
    x_true, _ = controller.solve(batch[keys.X0], batch[keys.FUTURE])
i = int(out[keys.REGRET].argmax())
H, F = info.history_len, info.horizon
t_hist, t_fut = torch.arange(H), torch.arange(H, H + F)
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 3.6))
ax0.plot(t_hist, batch[keys.HISTORY][i, :, 0], "k-", label="history $s_H$")
ax0.plot(t_fut, batch[keys.FUTURE][i, :, 0], "k--", label="future $s_F$")
ax0.plot(t_fut, out[keys.FORECAST][i, :, 0].detach(), "C1-", label=r"forecast $\hat s_F$ (untrained)")
ax0.plot(torch.arange(H - 1, H + F), x_true[i, :, 0], "C0:", label="plan on the truth")
ax0.plot(torch.arange(H - 1, H + F), x_hat[i, :, 0], "C1:", label="plan on the forecast")
ax0.set(xlabel="t", title=f"sample {i}: regret {out[keys.REGRET][i].item():.2f}")
ax0.legend(fontsize=8)
ax1.bar(range(len(terms)), [v.mean().item() for v in terms.values()], color=["C3", "C1", "C2"])
ax1.set_xticks(range(len(terms)), ["regret", r"$\lambda_f$ term", r"$-\lambda_a$ term"])
ax1.set(title=f"terms of $\\mathcal{{J}}$ = {J:.2f} (batch means)")
fig.tight_layout()
plt.show()
