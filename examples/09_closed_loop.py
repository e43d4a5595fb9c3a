"""
Closed-loop evaluation in a torchrl environment
===============================================

The paper scores an *open-loop* plan: one forecast, one MPC solve, the plan scored against
the true future. A robot runs *closed-loop*: at every step it forecasts, plans, applies the
first control, observes the next value, and plans again. :mod:`robustgame.envs` runs that
loop as a batched torchrl environment, so any forecaster + controller pair is a torchrl
policy and ``env.rollout(K, policy)`` is a closed-loop episode.

Here two forecasters track ARIMA series for K steps with the ARIMA experiment's controller:
*persistence* (every future value is the last one seen) and a briefly trained MLP, next to
the perfect forecaster that knows the true future. Then we compare their open-loop and
closed-loop costs on clean and on shifted (OoD) series.
"""

import os

import matplotlib.pyplot as plt
import torch
from tensordict.nn import TensorDictModule

import robustgame as rg
from robustgame import keys
from robustgame.envs import SeriesTrackingEnv, TrueFuture, closed_loop_costs, long_series, mpc_policy

TINY = os.environ.get("ROBUSTGAME_EXAMPLE_SIZE") == "tiny"
N_TRAIN, N_TEST, EPOCHS = (64, 8, 20) if TINY else (1000, 200, 150)
H = F = 25
K = 10 if TINY else 25  # closed-loop steps per episode
torch.manual_seed(0)

# %%
# Data, controller and the two forecasters
# ----------------------------------------
# :meth:`~robustgame.datasets.arima.ArimaDataset.long_split` continues each test series K
# steps with the same generator: the first H + F values of every row *are* the open-loop test
# sample. The controller is the ARIMA configuration's: ``x_{t+1} = x_t − u_t``, tracking the
# series with ``|u| ≤ 1``.
ds = rg.make("dataset", "arima", seed=0, n_train=N_TRAIN, n_test=N_TEST, n_ood=N_TEST, real_series=())
train = ds.split("train")
controller = rg.make("controller", "mpc_native", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=F,
                     u_min=-1.0, u_max=1.0, x_min=-2.0, x_max=12.0)


class LastValue(torch.nn.Module):
    """Persistence: ``forecast[:, t] = history[:, -1]`` for every t."""

    def forward(self, history):
        return history[:, -1:].expand(-1, F, -1)


persistence = TensorDictModule(LastValue(), in_keys=[keys.HISTORY], out_keys=[keys.FORECAST])

mlp = rg.make("forecaster", "mlp", history_len=H, in_channels=1, horizon=F, out_channels=1, hidden_size=32,
              **ds.normalizer.as_kwargs())
opt = torch.optim.Adam(mlp.parameters(), lr=3e-3)
mse_log = []
for epoch in range(EPOCHS):  # a short MSE fit, full batch
    loss = (mlp.predict(train[keys.HISTORY]) - train[keys.FUTURE]).pow(2).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
    mse_log.append(loss.item())
print(f"MLP training MSE {mse_log[0]:.3f} -> {mse_log[-1]:.4f} after {EPOCHS} full-batch steps")

# %%
# One episode, step by step
# -------------------------
# The environment observes the last H values (``"history"``), the state (``"x0"``) and,
# privileged, the true next F values (``"future"``, read only by the perfect forecaster).
# :func:`~robustgame.envs.mpc_policy` chains forecaster → controller → first control; an
# adversary passed as its third argument would perturb the history at every step.
series = long_series(ds, "test", K)  # {"series": [N, H + F + K, 1], "x0": [N, 1]}
env = SeriesTrackingEnv(controller, series["series"].double(), series["x0"].double(), H, K)
policies = {"perfect": TrueFuture(), "persistence": persistence, "mlp": mlp}
with torch.no_grad():
    rollouts = {name: env.rollout(K, mpc_policy(f, controller)) for name, f in policies.items()}
print(rollouts["mlp"])

# %%
# The picture, for the series with the highest level (where ``|u| ≤ 1`` binds while the state
# climbs): the state x should follow the true series s from step H on, with little effort u.
# ``x_{k+1} = x_k − u_k`` tracks ``s_{H+k}``, so x starts at step H − 1.
row = int(series["series"][:, H:, 0].mean(1).argmax())
s = series["series"][row, :, 0]
fig, (ax_x, ax_u) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
ax_x.plot(torch.arange(s.numel()), s, color="k", lw=1, label="true series s")
ax_x.axvline(H - 1, color="0.7", ls=":")
for name, td in rollouts.items():
    x = torch.cat([td[keys.X0][row, :1, 0], td["next", keys.X0][row, :, 0]])
    ax_x.plot(H - 1 + torch.arange(K + 1), x, marker=".", label=f"x ({name})")
    ax_u.step(H - 1 + torch.arange(K), td["action"][row, :, 0], where="post", label=name)
ax_x.set_ylabel("x, s")
ax_x.legend(fontsize=8)
for bound in (-1.0, 1.0):
    ax_u.axhline(bound, color="0.7", ls="--")
ax_u.set_ylabel("u (|u| ≤ 1)")
ax_u.set_xlabel("time step")
fig.suptitle("closed loop: forecast, plan, apply u_0, observe, re-plan")
fig.tight_layout()
plt.show()

# %%
# Open-loop and closed-loop costs, clean and shifted
# --------------------------------------------------
# :func:`~robustgame.envs.closed_loop_costs` returns each episode's cost: the tracking cost of
# the true series actually achieved plus the effort, summed over the K steps (what the
# ``closed_loop`` condition reports). The open-loop cost is the paper's: J^C of the *first*
# plan, scored against the true future. The perfect forecaster's cost is the floor.
open_loop, closed_loop = {}, {}
for split in ("test", "ood"):
    long = long_series(ds, split, K)
    closed_loop[split] = {name: closed_loop_costs(f, controller, long, K) for name, f in policies.items()}
    first = long["series"][:, :H + F].double()
    with torch.no_grad():
        open_loop[split] = {}
        for name, f in policies.items():
            td = SeriesTrackingEnv(controller, long["series"].double(), long["x0"].double(), H, K).reset()
            u = mpc_policy(f, controller)(td)[keys.PLAN_U]
            open_loop[split][name] = controller.control_cost(u, td[keys.X0], first[:, H:])
print(f"{'':12s} {'open, clean':>12s} {'closed, clean':>14s} {'open, OoD':>10s} {'closed, OoD':>12s}")
for name in policies:
    print(f"{name:12s} {open_loop['test'][name].mean():12.3f} {closed_loop['test'][name].mean():14.3f} "
          f"{open_loop['ood'][name].mean():10.3f} {closed_loop['ood'][name].mean():12.3f}")

# %%
# Re-planning forgives a forecast that lags (persistence corrects itself at every step), but
# the loop also asks the forecaster about windows the open-loop test never shows it: every
# ARIMA training history starts at the series' first value ``s_0 = 1``, while at step k the
# window starts k steps later, after the transient. The forecast error by window offset says
# how far a forecaster carries over:
offsets = [0, K // 2, K - 1]
long = long_series(ds, "test", K)["series"]
print("window offset k:      " + "  ".join(f"{k:8d}" for k in offsets))
for name, predict in (("persistence", LastValue()), ("mlp", mlp.predict)):
    with torch.no_grad():
        mse = [(predict(long[:, k:k + H]) - long[:, k + H:k + H + F]).pow(2).mean().item() for k in offsets]
    print(f"{name:12s} MSE:      " + "  ".join(f"{m:8.5f}" for m in mse))
