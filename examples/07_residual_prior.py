"""
Forecasting residuals on a physical prior
=========================================

On the lane change the OoD test set is a speed shift: every car drives faster than 35 m/s,
and the training data stays below. A forecaster that maps histories to futures must then
extrapolate to speeds it never saw. A constant-velocity rollout of the ego's last state
extrapolates to any speed for free. The ``residual`` forecaster keeps that prior and learns
only the correction: ``forecast = prior(history) + σ_F · MLP(history)``. The MLP's last layer
starts at zero, so before training the forecaster *is* the prior. With ``inputs="relative"`` the
MLP sees the history in the ego's moving frame instead, so the faster road does not reach it.

This example fits a plain MLP and the residual forecaster, with absolute and with relative
inputs, with MSE on the same few trials.
It compares them with the prior alone by the regret of the MPC that plans on their forecasts,
in distribution and OoD, and draws OoD forecasts on the road.
"""

import os

import matplotlib.pyplot as plt
import torch

import robustgame as rg
from robustgame import keys
from robustgame.controllers.dynamics import double_integrator
from robustgame.datasets.lane_change import LANE_WIDTH

torch.manual_seed(0)
TINY = os.environ.get("ROBUSTGAME_EXAMPLE_SIZE") == "tiny"
N_TRAIN, N_TEST, N_OOD, STEPS = (8, 3, 3, 40) if TINY else (96, 6, 30, 600)
BATCH = 32

# %%
# The data and the prior
# ----------------------
# The prior needs the time step and the channel names, and it reads both from the dataset's
# ``info``. It finds the ego's position channels (``ego_px``, ``ego_py``) and their velocities
# (``ego_vx``, ``ego_vy``) by name, not by position. A dataset without velocity channels, or
# without a clock (ARIMA), gets a ``PriorMismatchError`` when the prior is made.
data = rg.make("dataset", "lane_change", seed=0, n_train=N_TRAIN, n_test=N_TEST, n_ood=N_OOD, progress=False)
info = data.info
train, test, ood = data.split("train"), data.split("test"), data.split("ood")
sizes = dict(history_len=info.history_len, in_channels=info.in_channels, horizon=info.horizon,
             out_channels=info.out_channels)
prior = rg.make("prior", "constant_velocity", **sizes, dataset_info=info)
print(prior)
print(f"speeds: train up to {train[keys.HISTORY][..., 2].max():.1f} m/s, OoD from "
      f"{ood[keys.HISTORY][..., 2].min():.1f} m/s")

# %%
# Two forecasters, fitted the same way
# ------------------------------------
# The residual forecaster takes the arguments of every forecaster, and also ``prior``,
# ``inner`` (the network that learns the correction; its own arguments pass through) and
# ``dataset_info``. The runner passes ``dataset_info`` itself, so a configuration only says
# ``forecaster: {name: residual, prior: constant_velocity, inner: mlp, hidden_size: 64}``.
# ``inputs="relative"`` feeds the MLP ``history − prior.frame(history)``: for the constant-velocity
# prior, every position measured from the ego's last position rolled back at its last velocity,
# every velocity from the ego's last velocity. A speed that every car shares then changes nothing
# the MLP sees (``configs/lane_change_residual.yaml`` uses it).
stats = data.normalizer.as_kwargs()
future_std = torch.tensor(stats["future_std"])
models = {
    "MLP": rg.make("forecaster", "mlp", **sizes, hidden_size=64, **stats),
    "prior + residual": rg.make("forecaster", "residual", **sizes, prior="constant_velocity", inner="mlp",
                                hidden_size=64, dataset_info=info, **stats),
    "relative residual": rg.make("forecaster", "residual", **sizes, prior="constant_velocity", inner="mlp",
                                 hidden_size=64, dataset_info=info, inputs="relative", **stats),
}
with torch.no_grad():
    starts_as_prior = torch.equal(models["prior + residual"].predict(ood[keys.HISTORY]), prior(ood[keys.HISTORY]))
print("before training, the residual forecaster equals its prior exactly:", starts_as_prior)

losses = {}
for name, model in models.items():
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    batches = torch.Generator().manual_seed(0)  # both models see the same minibatches
    losses[name] = []
    for _ in range(STEPS):
        batch = train[torch.randint(0, len(train), (BATCH,), generator=batches)]
        loss = ((model.predict(batch[keys.HISTORY]) - batch[keys.FUTURE]) / future_std).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses[name].append(loss.item())

# %%
# What the controller pays
# ------------------------
# The ego's MPC of ``configs/lane_change.yaml`` plans on each forecast; the regret is
# J^C(plan on the forecast) − J^C(plan on the truth), both scored against the true future.
A, B = double_integrator(info.dt, dims=2)
controller = rg.make("controller", "mpc_native", A=A, B=B, Q=torch.eye(4), R=torch.eye(2), horizon=info.horizon,
                     u_min=[-6.0, -4.0], u_max=[3.0, 4.0], x_min=[-float("inf"), -float("inf"), 0.0, -6.0],
                     x_max=[float("inf"), float("inf"), 60.0, 6.0])
splits = {"test": test, "ood": ood}
with torch.no_grad():
    forecasts = {"prior": {s: prior(d[keys.HISTORY]) for s, d in splits.items()}}
    for name, model in models.items():
        forecasts[name] = {s: model.predict(d[keys.HISTORY]) for s, d in splits.items()}
    regret = {}
    for name, fc in forecasts.items():
        regret[name] = {}
        for s, d in splits.items():
            _, u_hat = controller.solve(d[keys.X0], fc[s])
            _, u_true = controller.solve(d[keys.X0], d[keys.FUTURE])
            regret[name][s] = (controller.control_cost(u_hat, d[keys.X0], d[keys.FUTURE])
                               - controller.control_cost(u_true, d[keys.X0], d[keys.FUTURE]))
print(f"{'mean regret':>18} {'test':>9} {'OoD':>9}")
for name, r in regret.items():
    print(f"{name:>18} {r['test'].mean():9.2f} {r['ood'].mean():9.2f}")
with torch.no_grad():  # the relative residual moves with a speed every car shares, as the physics does
    dv, t = 5.0, info.dt * torch.arange(info.history_len)
    faster = test[keys.HISTORY].clone()
    for car in (0, 4):  # ego px, py, vx, vy, then the other car's
        faster[..., car] += dv * t
        faster[..., car + 2] += dv
    f_rel = models["relative residual"]
    shift = f_rel.predict(faster) - f_rel.predict(test[keys.HISTORY])
print(f"every car {dv} m/s faster: the relative residual forecaster's vx moves by "
      f"{shift[..., 2].min():.4f}..{shift[..., 2].max():.4f} m/s")

# %%
# OoD forecasts on the road
# -------------------------
# Left: one OoD window per row, in the ego's frame at the last history step (px = 0). Black: the
# ego's history and (dashed) its true future; green: the constant-velocity prior; orange: the
# prior plus the learned residual; grey dotted: the plain MLP. Right: the forward speed each
# forecast carries. The MLP's speed falls back to the training range at once. The residual
# forecaster with absolute inputs starts from the prior's speed and learns the lateral motion of
# the lane change, which the prior alone ignores. But its correction was learned in the training
# range only: on OoD inputs it pulls the speed back towards the training speeds as the horizon
# grows, and the MPC tracks the speed too. The relative residual (red) never sees the speed
# itself, only how the cars move against the ego's constant-velocity frame, so its correction
# carries over to the faster road. (The lateral axis is stretched: the lanes are 4 m wide, the
# windows about 150 m long.)
shown = min(3, len(ood))
fig, axes = plt.subplots(shown, 2, figsize=(12, 2.4 * shown), squeeze=False, gridspec_kw={"width_ratios": [3, 1]})
h, f = ood[keys.HISTORY], ood[keys.FUTURE]
styles = {"prior": dict(color="C2", ls="-", label="constant-velocity prior"),
          "prior + residual": dict(color="C1", ls="-", label="prior + residual"),
          "relative residual": dict(color="C3", ls="-", label="prior + residual, relative inputs"),
          "MLP": dict(color="0.45", ls=":", label="plain MLP")}
steps = torch.arange(1, info.horizon + 1)
for i in range(shown):
    road, speed = axes[i, 0], axes[i, 1]
    for edge in (LANE_WIDTH / 2, -1.5 * LANE_WIDTH):
        road.axhline(edge, color="0.3", lw=1.5)
    road.axhline(-LANE_WIDTH / 2, color="0.3", lw=1, ls="--")
    road.plot(h[i, :, 0], h[i, :, 1], "k-", lw=2, label="ego (history)")
    road.plot(f[i, :, 0], f[i, :, 1], "k--", lw=1.5, label="ego (true future)")
    speed.plot(steps, f[i, :, 2], "k--", lw=1.5)
    for name, style in styles.items():
        fc = forecasts[name]["ood"][i]
        road.plot(fc[:, 0], fc[:, 1], lw=2, **style)
        speed.plot(steps, fc[:, 2], lw=2, **{k: v for k, v in style.items() if k != "label"})
    road.set(ylim=(-1.5 * LANE_WIDTH - 0.5, LANE_WIDTH / 2 + 0.5), ylabel="py [m]",
             title=f"OoD window {i} (ego at {h[i, -1, 2]:.1f} m/s); regret: prior {regret['prior']['ood'][i]:.0f}, "
                   f"prior + residual {regret['prior + residual']['ood'][i]:.0f}, relative "
                   f"{regret['relative residual']['ood'][i]:.0f}, MLP {regret['MLP']['ood'][i]:.0f}",
             )
    road.title.set_fontsize(9)
    speed.set(ylabel="vx [m/s]")
axes[-1, 0].set_xlabel("px [m] (from the ego at the last history step)")
axes[-1, 1].set_xlabel("future step (0.1 s)")
axes[0, 0].legend(loc="lower left", fontsize=7, ncol=3)
fig.tight_layout()
plt.show()
