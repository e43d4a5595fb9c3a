"""
Compare game solvers on a small game
====================================

The solvers of robustgame work on any two parameter sets and any scalar closure, not only
on the forecasting game, so they can be checked on games whose answer is known. Take

.. math::

   \\min_x \\max_y \\; f(x, y) = -3x^2 - y^2 + 4xy .

At the origin ``∇²_xx f = −6 < 0``: the minimiser would gain by moving alone, so (0, 0) is
*not* a local Nash equilibrium. But ``∇²_yy f = −2 < 0`` and the Schur complement
``∇²_xx − ∇²_xy (∇²_yy)⁻¹ ∇²_yx = −6 + 8 = 2 > 0``: once the maximiser answers every move of
the minimiser, the origin is a local *minimax* point (Stackelberg). This is the situation
follow-the-ridge was designed for (Wang, Zhang & Ba, ICLR 2020), and a common one in the
forecasting game (see :doc:`/concepts`).
"""

import os

import matplotlib.pyplot as plt
import numpy as np
import torch

import robustgame as rg

STEPS = 60 if os.environ.get("ROBUSTGAME_EXAMPLE_SIZE") == "tiny" else 150
LR = 0.05
START = (1.0, 1.5)


def f(x, y):
    return -3 * x**2 - y**2 + 4 * x * y


# %%
# Run each solver from the same start
# -----------------------------------
# Parameters are plain tensors here (a list per player); for the forecasting game they are
# a forecaster's and an adversary's parameters. The closure only *evaluates* the game;
# each solver takes the derivatives it needs (follow-the-ridge also takes Hessian-vector
# products, by double backward).
SOLVERS = {
    "simultaneous_gda": dict(lr_min=LR, lr_max=LR),
    "alternating_adam": dict(lr_min=LR, lr_max=LR),
    "follow_the_ridge": dict(lr_min=LR, lr_max=LR),
}
trajectories, last_logs, final = {}, {}, {}
for name, options in SOLVERS.items():
    x = torch.tensor([START[0]], dtype=torch.float64, requires_grad=True)
    y = torch.tensor([START[1]], dtype=torch.float64, requires_grad=True)
    solver = rg.make("solver", name, min_params=[x], max_params=[y], **options)
    path = [START]
    for _ in range(STEPS):
        last_logs[name] = solver.step(lambda: f(x, y).sum())
        path.append((x.item(), y.item()))
    trajectories[name] = np.array(path)
    final[name] = (x, y)
    print(f"{name:17s} after {STEPS} steps: (x, y) = ({x.item():+.3e}, {y.item():+.3e}), "
          f"|∇x f| = {last_logs[name]['grad_norm_min']:.2e}")

# %%
# Simultaneous GDA is linear on this game: ``z ← (I + η M) z`` with
# ``M = [[6, −4], [4, −2]]``, whose eigenvalue 2 is doubled, so every start except the origin
# is pushed *away* at a rate of about ``(1 + 2η)`` per step. Follow-the-ridge adds the
# correction ``η (∇²_yy)⁻¹ ∇²_yx ∇_x f`` to the maximiser's step, which keeps ``y`` on the
# ridge ``y*(x) = 2x`` of best responses, and converges. Alternating Adam, the paper's solver,
# does not find this point either: the maximiser's answer to each minimiser step is not
# enough to hold ``y`` on the ridge, and the pair drifts away from the origin.
M = np.array([[6.0, -4.0], [4.0, -2.0]])
print("eigenvalues of I + ηM:", np.linalg.eigvals(np.eye(2) + LR * M))

# %%
# The phase portrait
# ------------------
# Background: contours of f and the field of simultaneous gradient play
# ``(−∂f/∂x, +∂f/∂y)``; the dashed line is the ridge ``∂f/∂y = 0``.
g = np.linspace(-2.5, 2.5, 41)
X, Y = np.meshgrid(g, g)
fig, ax = plt.subplots(figsize=(6.4, 5.6))
ax.contour(X, Y, f(X, Y), levels=20, cmap="Greys", linewidths=0.6)
ax.streamplot(X, Y, -(-6 * X + 4 * Y), -2 * Y + 4 * X, color="0.75", density=0.9, linewidth=0.6)
ax.plot(g, 2 * g, "k--", lw=1, label="ridge $y^*(x) = 2x$")
for (name, path), colour in zip(trajectories.items(), ["C3", "C1", "C0"]):
    ax.plot(path[:, 0], path[:, 1], "-", color=colour, lw=2, label=name)
ax.plot(*START, "ko", ms=6)
ax.plot(0, 0, "k*", ms=12, label="local minimax (0, 0)")
ax.set(xlim=(-2.5, 2.5), ylim=(-2.5, 2.5), xlabel="x (minimiser)", ylabel="y (maximiser)",
       title=r"$f(x, y) = -3x^2 - y^2 + 4xy$")
ax.legend(loc="lower right", fontsize=8)
plt.show()

# %%
# What kind of point did follow-the-ridge find?
# ---------------------------------------------
# :func:`~robustgame.solvers.equilibrium.check_equilibrium` tests the first- and second-order conditions (on the
# dense Hessian here; with Lanczos on Hessian-vector products for large models).
x, y = final["follow_the_ridge"]
report = rg.check_equilibrium(lambda: f(x, y).sum(), [x], [y])
print(report)
