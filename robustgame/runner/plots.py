"""The run's figures (matplotlib, Agg backend; every file written atomically).

* ``costs.png`` — mean per-sample cost of each scheme on each test condition with its 95 %
  interval (the paper's Fig. 3);
* ``trajectories.png`` — forecasts of each scheme against the truth on OoD examples, with
  each forecast's control cost J^C(û) in the legend (the paper's Fig. 4);
* ``training.png`` — 𝒥 and both players' gradient norms over the game's iterations, and the
  MSE losses of pre-training and fine-tuning.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from robustgame.runner.checkpoint import atomic_path  # noqa: E402

__all__ = ["SCHEME_STYLE", "CONDITION_LABELS", "plot_costs", "plot_trajectories", "plot_training"]

#: Colours of the paper's figures: Original blue, Data Added orange, Random green, Robust red.
SCHEME_STYLE = {
    "original": ("Original", "tab:blue"),
    "data_added": ("Data Added", "tab:orange"),
    "random": ("Random", "tab:green"),
    "robust": ("Robust", "tab:red"),
}
CONDITION_LABELS = {"original": "Original", "ood": "OoD", "adversarial": "Synthetic Adversarial", "real": "Real series"}


def _save(fig, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130, bbox_inches="tight", format="png")
    plt.close(fig)


def plot_costs(schemes: Mapping[str, Mapping[str, Mapping[str, Any]]], path: str | Path, title: str = "") -> None:
    """Grouped bars: one group per condition, one bar per scheme, 95 % intervals as error bars."""
    names = list(schemes)
    conditions = list(next(iter(schemes.values())))
    width = 0.8 / len(names)
    fig, axes = plt.subplots(1, len(conditions), figsize=(3.2 * len(conditions), 3.4), squeeze=False)
    for ax, cond in zip(axes[0], conditions):
        for i, s in enumerate(names):
            e = schemes[s][cond]
            label, colour = SCHEME_STYLE[s]
            lo, hi = e["ci95"]
            ax.bar(i * width, e["mean"], width * 0.9, color=colour, label=label,
                   yerr=[[e["mean"] - lo], [hi - e["mean"]]], capsize=3)
        ax.set_title(CONDITION_LABELS.get(cond, cond))
        ax.set_xticks([])
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel(r"overall cost $\mathcal{J}$ (mean, 95 % CI)")
    axes[0][-1].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)


def plot_trajectories(
    history: np.ndarray, future: np.ndarray, forecasts: Mapping[str, np.ndarray], control_costs: Mapping[str, np.ndarray],
    path: str | Path, channel_names: Sequence[str] | None = None, title: str = "",
) -> None:
    """Forecasts of each scheme against the truth.

    Args:
        history: ``[K, H, p]`` histories of K examples; future ``[K, F, q]`` their truth.
        forecasts: scheme -> ``[K, F, q]``; control_costs: scheme -> ``[K]`` J^C(û) on the truth.
        channel_names: the history's channel names. With ``<car>px``/``<car>py`` channels (the
            lane change) each panel is the road plane: every car's history, and the ego's future
            (the future's channels 0 and 1); otherwise each panel is channel 0 over time.
    """
    K = history.shape[0]
    names = list(channel_names or [])
    # planar data (the lane change): channels named <car>px / <car>py, the first car is the ego
    cars = [n[:-2] for n in names if n.endswith("px") and n[:-2] + "py" in names]
    planar = bool(cars)
    fig, axes = plt.subplots(1, K, figsize=(4.2 * K, 3.4), squeeze=False)
    H = history.shape[1]
    for k, ax in enumerate(axes[0]):
        if planar:
            for j, car in enumerate(cars):
                ix, iy = names.index(car + "px"), names.index(car + "py")
                ax.plot(history[k, :, ix], history[k, :, iy], color="0.3" if j == 0 else "goldenrod", lw=1.5,
                        label=f"{car.rstrip('_') or 'ego'} history")
            ax.plot(future[k, :, 0], future[k, :, 1], "k--", lw=1.5, label="ego truth")
            for s, f in forecasts.items():
                label, colour = SCHEME_STYLE[s]
                ax.plot(f[k, :, 0], f[k, :, 1], color=colour, lw=1.3,
                        label=f"{label}: $J^C$={control_costs[s][k]:.3g}")
            ax.set_xlabel("px [m]")
            ax.set_ylabel("py [m]")
        else:
            t_hist = np.arange(-H + 1, 1)
            t_fut = np.arange(1, future.shape[1] + 1)
            ax.plot(t_hist, history[k, :, 0], color="0.3", lw=1.5, label="history")
            ax.plot(t_fut, future[k, :, 0], "k--", lw=1.5, label="truth")
            for s, f in forecasts.items():
                label, colour = SCHEME_STYLE[s]
                ax.plot(t_fut, f[k, :, 0], color=colour, lw=1.3, label=f"{label}: $J^C$={control_costs[s][k]:.3g}")
            ax.set_xlabel("time step")
            ax.set_ylabel(names[0] if names else "s")
        ax.set_title(f"OoD example {k + 1}")
        ax.legend(fontsize=7, frameon=False)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)


def plot_training(game_log: Mapping[str, Sequence[float]], mse_logs: Mapping[str, Sequence[float]],
                  path: str | Path, converged_at: int | None = None) -> None:
    """𝒥 and gradient norms over the game's iterations; MSE losses over epochs."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
    J = np.asarray(game_log.get("game_cost", []), dtype=float)
    it = np.arange(1, len(J) + 1)
    axes[0].plot(it, J, color="tab:red")
    axes[0].set_title(r"game cost $\mathcal{J}$")
    axes[0].set_xlabel("iteration")
    for key, label, colour in (("grad_norm_min", r"$\|\nabla_{\theta_f}\mathcal{J}\|$ (forecaster)", "tab:blue"),
                               ("grad_norm_max", r"$\|\nabla_{\theta_a}\mathcal{J}\|$ (adversary)", "tab:purple")):
        g = np.asarray(game_log.get(key, []), dtype=float)
        if g.size:
            axes[1].semilogy(np.arange(1, g.size + 1), np.maximum(g, 1e-16), color=colour, label=label)
    axes[1].set_title("gradient norms")
    axes[1].set_xlabel("iteration")
    axes[1].legend(fontsize=8, frameon=False)
    for name, losses in mse_logs.items():
        if len(losses):
            label, colour = SCHEME_STYLE.get(name, (name, "0.3"))
            axes[2].semilogy(np.arange(1, len(losses) + 1), losses, color=colour, label=label)
    axes[2].set_title("MSE training loss (normalised)")
    axes[2].set_xlabel("epoch")
    axes[2].legend(fontsize=8, frameon=False)
    if converged_at is not None:
        for ax in axes[:2]:
            ax.axvline(converged_at, color="0.5", ls=":", lw=1)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
