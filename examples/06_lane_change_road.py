"""
Lane-change forecasts on the road
=================================

Two cars on a straight two-lane road swap lanes. The forecaster sees both cars for
``H = 20`` steps (0.1 s each) and forecasts the ego car's next ``F = 20`` states; the MPC
plans the ego's accelerations to track that forecast. The paper's human driving data is not
public, so ``lane_change`` simulates the interactions with highway-env's models of human
drivers (IDM car following, MOBIL lane changes; see
:mod:`robustgame.datasets.lane_change`).

This example generates a few trials, fits a forecaster with MSE, and draws its forecasts and
the plans made on them on the road.
"""

import os

import matplotlib.pyplot as plt
import torch
from matplotlib.patches import Rectangle

import robustgame as rg
from robustgame import keys
from robustgame.controllers.dynamics import double_integrator
from robustgame.datasets.lane_change import LANE_WIDTH

torch.manual_seed(0)
TINY = os.environ.get("ROBUSTGAME_EXAMPLE_SIZE") == "tiny"
N_TRAIN, N_TEST, STEPS = (8, 3, 30) if TINY else (96, 6, 500)

# %%
# The data
# --------
# Each sample: ``history`` ``[N, 20, 8]`` (ego px, py, vx, vy, then the other car's), ``future``
# ``[N, 20, 4]`` (the ego's) and ``x0`` ``[N, 4]`` (the ego's state at the last history step).
# px is measured from the ego's position at that step; the ego drives from the lane at
# py = 0 to the one at py = −4 m, the other car the other way. Simulated splits are cached on
# disk (``$ROBUSTGAME_CACHE``, default ``~/.cache/robustgame``), keyed by every parameter.
data = rg.make("dataset", "lane_change", seed=0, n_train=N_TRAIN, n_test=N_TEST, n_ood=N_TEST, progress=False)
info = data.info
train, test = data.split("train"), data.split("test")
print(train)
print("channels:", info.channel_names, "| adversary may perturb:",
      [info.channel_names[c] for c in info.adversary_channels])

# %%
# A forecaster, fitted with MSE
# -----------------------------
stats = data.normalizer.as_kwargs()
forecaster = rg.make("forecaster", "mlp", history_len=info.history_len, in_channels=info.in_channels,
                     horizon=info.horizon, out_channels=info.out_channels, hidden_size=64, **stats)
future_std = torch.tensor(stats["future_std"])
optimizer = torch.optim.Adam(forecaster.parameters(), lr=3e-3)
losses = []
for _ in range(STEPS):
    loss = ((forecaster.predict(train[keys.HISTORY]) - train[keys.FUTURE]) / future_std).pow(2).mean()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    losses.append(loss.item())
print(f"training MSE (normalised): {losses[0]:.3f} -> {losses[-1]:.4f}")

# %%
# The ego's controller
# --------------------
# A double integrator with ``Q = I₄``, ``R = I₂`` and the acceleration and speed bounds of
# ``configs/lane_change.yaml``.
A, B = double_integrator(info.dt, dims=2)
controller = rg.make("controller", "mpc_native", A=A, B=B, Q=torch.eye(4), R=torch.eye(2), horizon=info.horizon,
                     u_min=[-6.0, -4.0], u_max=[3.0, 4.0], x_min=[-float("inf"), -float("inf"), 0.0, -6.0],
                     x_max=[float("inf"), float("inf"), 60.0, 6.0])
with torch.no_grad():
    forecast = forecaster.predict(test[keys.HISTORY])
    x_plan, u_plan = controller.solve(test[keys.X0], forecast)
    _, u_true = controller.solve(test[keys.X0], test[keys.FUTURE])
    cost_forecast_plan = controller.control_cost(u_plan, test[keys.X0], test[keys.FUTURE])
    cost_true_plan = controller.control_cost(u_true, test[keys.X0], test[keys.FUTURE])
for i in range(len(test)):
    print(f"test sample {i}: J^C(plan on forecast) = {cost_forecast_plan[i].item():8.2f}, "
          f"J^C(plan on truth) = {cost_true_plan[i].item():8.2f}")

# %%
# On the road
# -----------
# Each panel is one test window, in the ego's frame at the last history step (px = 0). Grey:
# the other car's history; black: the ego's; dashed: the ego's true future; orange: the
# forecast; blue: the positions the MPC plans from the forecast. (The lateral axis is
# stretched: the lanes are 4 m wide, the windows about 100 m long.)
shown = min(3, len(test))
fig, axes = plt.subplots(shown, 1, figsize=(10, 2.3 * shown), sharex=True, squeeze=False)
h, f = test[keys.HISTORY], test[keys.FUTURE]
for i, ax in enumerate(axes[:, 0]):
    for edge in (LANE_WIDTH / 2, -LANE_WIDTH / 2, -1.5 * LANE_WIDTH):
        ax.axhline(edge, color="0.3", lw=1.5 if edge != -LANE_WIDTH / 2 else 1, ls="-" if edge != -LANE_WIDTH / 2 else "--")
    ax.plot(h[i, :, 4], h[i, :, 5], "-", color="0.55", lw=2, label="other car (history)")
    ax.plot(h[i, :, 0], h[i, :, 1], "k-", lw=2, label="ego (history)")
    ax.plot(f[i, :, 0], f[i, :, 1], "k--", lw=1.5, label="ego (true future)")
    ax.plot(forecast[i, :, 0], forecast[i, :, 1], "-", color="C1", lw=2, label="forecast")
    ax.plot(x_plan[i, :, 0], x_plan[i, :, 1], ":", color="C0", lw=2, label="MPC plan on the forecast")
    for px, py, colour in ((h[i, -1, 0], h[i, -1, 1], "k"), (h[i, -1, 4], h[i, -1, 5], "0.55")):
        ax.add_patch(Rectangle((px - 2.5, py - 0.9), 5.0, 1.8, color=colour, alpha=0.8))
    ax.set(ylim=(-1.5 * LANE_WIDTH - 0.5, LANE_WIDTH / 2 + 0.5), ylabel="py [m]",
           title=f"test window {i}: regret {cost_forecast_plan[i].item() - cost_true_plan[i].item():.2f}")
axes[-1, 0].set_xlabel("px [m] (from the ego at the last history step)")
axes[0, 0].legend(loc="upper left", fontsize=7, ncol=3)
fig.tight_layout()
plt.show()
