"""
Differentiate through the MPC and check its gradients
=====================================================

The controller sits *inside* the loss: the forecaster is trained through the plan the MPC
makes on its forecast. So the plan must be differentiable with respect to the reference it
tracks, and the gradients must be right, also where control bounds are active.

This example plans a lane change for the lane-change experiment's ego car (a double
integrator, ``x = [px, py, vx, vy]``, ``u = [ax, ay]``, ``dt = 0.1`` s) with acceleration
bounds, looks at the sensitivity of the plan to the reference, and checks the gradients of
two controllers against finite differences with
:func:`~robustgame.controllers.gradcheck.check_gradients`.
"""

import os

import matplotlib.pyplot as plt
import torch

import robustgame as rg
from robustgame.controllers import check_gradients
from robustgame.controllers.dynamics import double_integrator

TINY = os.environ.get("ROBUSTGAME_EXAMPLE_SIZE") == "tiny"
F = 20  # horizon
N = 2 if TINY else 4  # batch rows
DT = 0.1

# %%
# The controller
# --------------
# ``double_integrator`` gives the exact zero-order-hold discretisation. The bound
# ``|ay| ≤ 2.5 m/s²`` is tight enough that a quick lane change saturates it.
A, B = double_integrator(DT, dims=2)
problem = dict(A=A, B=B, Q=torch.eye(4), R=0.1 * torch.eye(2), horizon=F,
               u_min=[-3.0, -2.5], u_max=[3.0, 2.5])
controller = rg.make("controller", "mpc_native", **problem)

# %%
# A batch of references: the ego at 25 m/s moving from py = 0 to py = −4 (the other lane)
# along a smooth (minimum-jerk) profile, faster in later rows.
t = torch.arange(1, F + 1, dtype=torch.float64) * DT
reference = torch.zeros(N, F, 4, dtype=torch.float64)
x0 = torch.tensor([[0.0, 0.0, 25.0, 0.0]], dtype=torch.float64).repeat(N, 1)
for i in range(N):
    T = 3.2 - 1.2 * i / (N - 1)  # manoeuvre time, 3.2 s down to 2 s
    s = (t / T).clamp(max=1.0)
    reference[i, :, 0] = 25.0 * t
    reference[i, :, 1] = -4.0 * (10 * s**3 - 15 * s**4 + 6 * s**5)
    reference[i, :, 2] = 25.0
    reference[i, :, 3] = -4.0 * (30 * s**2 - 60 * s**3 + 30 * s**4) / T * (t < T)

x, u = controller.solve(x0, reference)
print("states", tuple(x.shape), "controls", tuple(u.shape))
print("rows with a saturated lateral acceleration:",
      [i for i in range(N) if (u[i, :, 1].abs() > 2.5 - 1e-9).any()])

# %%
# Gradients through the plan
# --------------------------
# How does the first lateral acceleration ``u_0[ay]`` depend on the reference's lateral
# position ``r_t[py]``? One backward pass gives the whole row of the Jacobian. Where the
# bound is active the control does not move with the reference at all (zero sensitivity):
# that is the derivative of the *constrained* problem, which an unconstrained
# approximation would get wrong.
ref = reference.clone().requires_grad_(True)
_, u_ref = controller.solve(x0, ref)
(grad,) = torch.autograd.grad(u_ref[:, 0, 1].sum(), ref)
sensitivity = grad[:, :, 1]  # [N, F]

fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 3.6))
for i in range(N):
    ax0.plot(reference[i, :, 0], reference[i, :, 1], "--", color=f"C{i}", lw=1)
    ax0.plot(x[i, :, 0].detach(), x[i, :, 1].detach(), "-", color=f"C{i}", label=f"row {i}")
    ax1.plot(t, sensitivity[i], "o-", color=f"C{i}", ms=3)
ax0.set(xlabel="px [m]", ylabel="py [m]", title="plans (solid) on references (dashed)")
ax0.legend(fontsize=8)
ax1.set(xlabel="time of the reference point [s]", ylabel=r"$\partial u_0[a_y] / \partial r_t[p_y]$",
        title="sensitivity of the first control")
fig.tight_layout()
plt.show()

# %%
# Check the gradients
# -------------------
# :func:`~robustgame.controllers.gradcheck.check_gradients` compares the autograd gradient of a random
# linear functional of the plan ``(x, u)`` with respect to x0 and the reference against
# central finite differences (``2·(n + F·q)`` batched solves). Use it for every controller
# you write (see :doc:`/howto/controller`). The same check runs here on ``mpc_qp``
# (qpsolvers/PIQP with an exact active-set polish and a KKT backward pass).
results = {}
for name in ("mpc_native", "mpc_qp"):
    ctrl = rg.make("controller", name, **problem)
    results[name] = check_gradients(ctrl, x0, reference, eps=1e-6, tol=1e-4)
    print(f"{name:10s} {results[name]}")

# %%
# Both controllers solve the same problem, so their plans agree to solver precision:
_, u_qp = rg.make("controller", "mpc_qp", **problem).solve(x0, reference)
print(f"max |u_native − u_qp| = {(u - u_qp).abs().max().item():.2e}")
