"""The run's figures (every file written atomically).

Drawn with matplotlib's object API (a :class:`~matplotlib.figure.Figure` on its own Agg
canvas): robustgame never changes the global backend nor opens a pyplot figure, so importing
it in a notebook leaves the notebook's plotting as it was.

* ``costs.png`` — box plots of the per-sample costs of each scheme on each test condition
  (the paper's Fig. 3), the mean as a diamond, on a log scale where the costs are skewed;
  ``kind="violin"`` draws violins and ``kind="bar"`` the means with their 95 % intervals; at most
  :data:`PANELS_PER_ROW` panels a row;
* ``differences.png`` — per example, each robust scheme's cost minus each baseline's on the same
  example (below zero: the robust scheme is better there), one panel per condition;
* ``trajectories.png`` — forecasts of each scheme against the truth on OoD examples, with
  each forecast's reported cost (the table's quantity) in the legend (the paper's Fig. 4);
* ``training.png`` — every trained scheme's curve: 𝒥 of each game scheme, its validation
  score, and the MSE losses of pre-training and fine-tuning.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import NullLocator

from robustgame.atomic_io import atomic_path
from robustgame.schemes.base import BASELINE, ROBUST

__all__ = ["condition_label", "scheme_styles", "cost_scale", "plot_costs", "plot_differences", "plot_trajectories",
           "plot_training", "PANELS_PER_ROW"]

#: at most this many condition panels in a row of ``costs.png`` and ``differences.png``
PANELS_PER_ROW = 4

#: colours for schemes that declare none (or are not registered here), in order of appearance
_SPARE_COLOURS = ("tab:brown", "tab:olive", "tab:cyan", "tab:gray", "gold", "navy", "lime")


def _registered(kind: str, name: str) -> Any:
    """The class registered as ``(kind, name)``, or ``None`` (a results file from elsewhere)."""
    from robustgame.errors import UnknownComponentError
    from robustgame.registry import REGISTRY

    try:
        return REGISTRY.spec(kind, name).factory
    except UnknownComponentError:
        return None


def _registered_style(name: str) -> tuple[str | None, str | None]:
    """The ``label`` and ``color`` a registered scheme declares (``None`` where it does not, or
    where no scheme of that name is registered)."""
    cls = _registered("scheme", name)
    return getattr(cls, "label", None), getattr(cls, "color", None)


def condition_label(name: str) -> str:
    """The label a registered condition declares, else ``name`` (an extra test set's own name)."""
    return getattr(_registered("condition", name), "label", None) or name


def scheme_styles(names: Iterable[str]) -> dict[str, tuple[str, str]]:
    """``name -> (label, colour)`` for every scheme in ``names``: the registered scheme's
    ``label`` and ``color`` (the paper's four: Original blue, Data Added orange, Random green,
    Robust red), else the name as label and a colour no other scheme in ``names`` uses."""
    names = list(names)
    styles = {n: _registered_style(n) for n in names}
    used = {c for _, c in styles.values() if c is not None}
    spare = iter([c for c in _SPARE_COLOURS if c not in used] + [f"C{i}" for i in range(10)])
    return {n: (label or n.replace("_", " ").capitalize(), colour or next(spare))
            for n, (label, colour) in styles.items()}


def _subplots(nrows: int, ncols: int, figsize: tuple[float, float]):
    """A figure on its own Agg canvas and its axes ``[nrows, ncols]`` (no pyplot, no global backend)."""
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, squeeze=False)


def _panel_grid(n: int, width: float, height: float):
    """``n`` panels of ``width`` x ``height`` inches, at most :data:`PANELS_PER_ROW` a row; the
    unused axes of the last row are removed. Returns the figure and the ``n`` axes in order."""
    cols = max(1, min(n, PANELS_PER_ROW))
    rows = max(1, -(-n // cols))
    fig, grid = _subplots(rows, cols, (width * cols + 1.0, height * rows))
    axes = list(grid.ravel())
    for ax in axes[n:]:
        ax.remove()
    return fig, axes[:n], grid


def _save(fig, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130, bbox_inches="tight", format="png")


def cost_scale(values: Sequence[np.ndarray], skew_ratio: float = 10.0) -> str:
    """``"log"`` when positive costs are skewed (the largest over ``skew_ratio`` times the
    median), ``"symlog"`` when they are skewed and some are 0 or negative, else ``"linear"``."""
    v = np.concatenate([np.asarray(a, dtype=float).ravel() for a in values]) if len(values) else np.zeros(0)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "linear"
    med = np.median(np.abs(v))
    skewed = med > 0 and np.abs(v).max() > skew_ratio * med
    if not skewed:
        return "linear"
    return "log" if (v > 0).all() else "symlog"


def _shown_conditions(schemes: Mapping[str, Mapping[str, Any]], conditions: Sequence[str] | None) -> list[str]:
    have = list(next(iter(schemes.values())))
    if conditions is None:
        return have
    missing = [c for c in conditions if c not in have]
    if missing:
        raise ValueError(f"conditions {missing} are not in the results (they have {have})")
    return list(conditions)


def plot_costs(schemes: Mapping[str, Mapping[str, Mapping[str, Any]]], path: str | Path, title: str = "",
               kind: str = "box", conditions: Sequence[str] | None = None) -> dict[str, dict[str, Any]]:
    """Per-sample costs, one panel per condition (at most :data:`PANELS_PER_ROW` a row), one
    box (or violin, or bar) per scheme.

    Args:
        schemes: ``results.json``'s ``schemes``: scheme -> condition -> ``{"mean", "ci95", "per_sample"}``.
        kind: ``"box"`` (default: median, quartiles, 1.5 IQR whiskers, outliers, the mean as a
            diamond), ``"violin"`` or ``"bar"`` (means with 95 % intervals).
        conditions: the conditions drawn, in this order (default: all, in the results' order).

    Returns:
        condition -> ``{"scale": "log" | "symlog" | "linear", "medians": {scheme: float}}``,
        what was drawn (for tests and captions).
    """
    if kind not in ("box", "violin", "bar"):
        raise ValueError(f"kind must be 'box', 'violin' or 'bar', got {kind!r}")
    names = list(schemes)
    styles = scheme_styles(names)
    conditions = _shown_conditions(schemes, conditions)
    fig, axes, grid = _panel_grid(len(conditions), 0.55 * len(names) + 0.8, 3.6)
    drawn: dict[str, dict[str, Any]] = {}
    for ax, cond in zip(axes, conditions):
        data = [np.asarray(schemes[s][cond].get("per_sample", [schemes[s][cond]["mean"]]), dtype=float) for s in names]
        data = [d[np.isfinite(d)] for d in data]
        colours = [styles[s][1] for s in names]
        pos = np.arange(len(names))
        scale = "linear" if kind == "bar" else cost_scale(data)
        if kind == "bar":
            for i, s in enumerate(names):
                e = schemes[s][cond]
                lo, hi = e["ci95"]
                ax.bar(i, e["mean"], 0.8, color=colours[i], yerr=[[e["mean"] - lo], [hi - e["mean"]]], capsize=3)
        elif kind == "violin":
            parts = ax.violinplot([d if d.size else [np.nan] for d in data], positions=pos, showmedians=True,
                                  showextrema=False)
            for body, c in zip(parts["bodies"], colours):
                body.set_facecolor(c)
                body.set_alpha(0.6)
        else:
            bp = ax.boxplot(data, positions=pos, widths=0.6, patch_artist=True, showmeans=True,
                            meanprops={"marker": "D", "markerfacecolor": "white", "markeredgecolor": "black",
                                       "markersize": 4},
                            medianprops={"color": "black"},
                            flierprops={"marker": ".", "markersize": 2, "alpha": 0.4})
            for box, c in zip(bp["boxes"], colours):
                box.set_facecolor(c)
                box.set_alpha(0.75)
        if scale == "symlog":
            pos_vals = np.concatenate([d[d > 0] for d in data]) if any((d > 0).any() for d in data) else np.ones(1)
            ax.set_yscale("symlog", linthresh=float(np.quantile(pos_vals, 0.05)))
        elif scale == "log":
            ax.set_yscale("log")
        if scale != "linear":
            # a tick and grid line per decade: the eight minor ticks per decade were half the
            # figure's drawing time (matplotlib lays out every tick), for little to read
            ax.yaxis.set_minor_locator(NullLocator())
        ax.set_title(condition_label(cond))
        ax.set_xticks(pos, [styles[s][0] for s in names], rotation=35, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        drawn[cond] = {"scale": scale, "medians": {s: float(np.median(d)) if d.size else float("nan")
                                                    for s, d in zip(names, data)}}
    what = {"box": "per-sample cost (box: quartiles; diamond: mean)", "violin": "per-sample cost",
            "bar": "mean cost, 95 % CI"}[kind]
    for row in grid:
        row[0].set_ylabel(r"overall cost $\mathcal{J}$" + f"\n{what}")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
    return drawn


def plot_differences(schemes: Mapping[str, Mapping[str, Mapping[str, Any]]], roles: Mapping[str, str],
                     path: str | Path, title: str = "", conditions: Sequence[str] | None = None
                     ) -> dict[str, dict[str, dict[str, float]]]:
    """Paired differences: per example, each robust scheme's cost minus each baseline's on the
    same example, one box per pair, one panel per condition; the dashed line is 0 (below it
    the robust scheme is better on that example). The pairing is what the Wilcoxon test of the
    table uses; a box plot of each scheme alone (``costs.png``) hides it.

    Args:
        schemes: ``results.json``'s ``schemes`` (with ``per_sample``).
        roles: scheme -> ``"baseline"``, ``"robust"`` or ``"reference"`` (results.json's ``roles``).
        conditions: the conditions drawn (default: all).

    Returns:
        condition -> ``"robust − baseline"`` -> ``{"median": ..., "share_below_zero": ...}``
        (empty, and no file written, where no robust scheme and baseline both ran).
    """
    names = list(schemes)
    robust = [s for s in names if roles.get(s) == ROBUST]
    baselines = [s for s in names if roles.get(s) == BASELINE]
    pairs = [(r, b) for r in robust for b in baselines]
    if not pairs:
        return {}
    conditions = _shown_conditions(schemes, conditions)
    styles = scheme_styles(names)
    fig, axes, grid = _panel_grid(len(conditions), 0.6 * len(pairs) + 0.9, 3.8)
    drawn: dict[str, dict[str, dict[str, float]]] = {}
    for ax, cond in zip(axes, conditions):
        data, labels, colours = [], [], []
        for r, b in pairs:
            a = np.asarray(schemes[r][cond].get("per_sample", []), dtype=float)
            c = np.asarray(schemes[b][cond].get("per_sample", []), dtype=float)
            d = a - c if a.shape == c.shape else np.zeros(0)  # not paired: nothing to draw
            data.append(d[np.isfinite(d)])
            labels.append(f"{styles[r][0]} − {styles[b][0]}")
            colours.append(styles[b][1])
        pos = np.arange(len(pairs))
        bp = ax.boxplot([d if d.size else [np.nan] for d in data], positions=pos, widths=0.6, patch_artist=True,
                        showmeans=True, medianprops={"color": "black"},
                        meanprops={"marker": "D", "markerfacecolor": "white", "markeredgecolor": "black",
                                   "markersize": 4},
                        flierprops={"marker": ".", "markersize": 2, "alpha": 0.4})
        for box, c in zip(bp["boxes"], colours):
            box.set_facecolor(c)
            box.set_alpha(0.6)
        ax.axhline(0.0, color="0.2", lw=1, ls="--")
        if cost_scale(data) != "linear":
            finite = np.concatenate([np.abs(d) for d in data if d.size]) if any(d.size for d in data) else np.ones(1)
            finite = finite[finite > 0]
            ax.set_yscale("symlog", linthresh=float(np.quantile(finite, 0.25)) if finite.size else 1.0)
            ax.yaxis.set_minor_locator(NullLocator())
        ax.set_title(condition_label(cond))
        ax.set_xticks(pos, labels, rotation=35, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        drawn[cond] = {lab: {"median": float(np.median(d)) if d.size else float("nan"),
                             "share_below_zero": float((d < 0).mean()) if d.size else float("nan")}
                       for lab, d in zip(labels, data)}
    for row in grid:
        row[0].set_ylabel("per-example cost difference\n(robust − baseline; < 0: robust better)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
    return drawn


def plot_trajectories(
    history: np.ndarray, future: np.ndarray, forecasts: Mapping[str, np.ndarray], costs: Mapping[str, np.ndarray],
    path: str | Path, channel_names: Sequence[str] | None = None, title: str = "", cost_label: str = "cost",
) -> None:
    """Forecasts of each scheme against the truth, the legend below each panel (off the data).

    Args:
        history: ``[K, H, p]`` histories of K examples; future ``[K, F, q]`` their truth.
        forecasts: scheme -> ``[K, F, q]``; costs: scheme -> ``[K]``, each example's cost as the
            table reports it (the runner passes the reported per-sample cost), shown in the legend
            as ``<cost_label>=...``.
        channel_names: the history's channel names. With ``<car>px``/``<car>py`` channels (the
            lane change) each panel is the road plane: every car's history, and the ego's future
            (the future's channels 0 and 1); otherwise each panel is channel 0 over time.
    """
    K = history.shape[0]
    styles = scheme_styles(forecasts)
    names = list(channel_names or [])
    # planar data (the lane change): channels named <car>px / <car>py, the first car is the ego
    cars = [n[:-2] for n in names if n.endswith("px") and n[:-2] + "py" in names]
    planar = bool(cars)
    fig, axes = _subplots(1, K, (4.2 * K, 3.4))
    H = history.shape[1]
    for k, ax in enumerate(axes[0]):
        if planar:
            for j, car in enumerate(cars):
                ix, iy = names.index(car + "px"), names.index(car + "py")
                # the other cars in grey, dotted with dots: no scheme's colour, no solid line
                ax.plot(history[k, :, ix], history[k, :, iy], color="0.3" if j == 0 else "0.55", lw=1.5,
                        ls="-" if j == 0 else ":", marker=None if j == 0 else ".", ms=3,
                        label=f"{car.rstrip('_') or 'ego'} history")
            ax.plot(future[k, :, 0], future[k, :, 1], "k--", lw=1.5, label="ego truth")
            for s, f in forecasts.items():
                label, colour = styles[s]
                ax.plot(f[k, :, 0], f[k, :, 1], color=colour, lw=1.3,
                        label=f"{label}: {cost_label}={costs[s][k]:.3g}")
            ax.set_xlabel("px [m]")
            ax.set_ylabel("py [m]")
        else:
            t_hist = np.arange(-H + 1, 1)
            t_fut = np.arange(1, future.shape[1] + 1)
            ax.plot(t_hist, history[k, :, 0], color="0.3", lw=1.5, label="history")
            ax.plot(t_fut, future[k, :, 0], "k--", lw=1.5, label="truth")
            for s, f in forecasts.items():
                label, colour = styles[s]
                ax.plot(t_fut, f[k, :, 0], color=colour, lw=1.3, label=f"{label}: {cost_label}={costs[s][k]:.3g}")
            ax.set_xlabel("time step")
            ax.set_ylabel(names[0] if names else "s")
        ax.set_title(f"OoD example {k + 1}")
        # below the panel, outside the data: a legend inside hid the forecasts it names
        ax.legend(fontsize=7, frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=1)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)


def plot_training(curves: Mapping[str, Mapping[str, Sequence[float]]], pretrain: Sequence[float],
                  path: str | Path) -> None:
    """Every trained scheme's curve: 𝒥 over the game schemes' steps, their validation scores
    over the steps they were checked at, and the MSE losses of pre-training and fine-tuning.

    Args:
        curves: scheme -> its :meth:`~robustgame.schemes.SchemeBase.training_curve`
            (``game_cost``, ``validation_step`` and ``validation``, or ``loss``).
        pretrain: the pre-training MSE loss per epoch.
    """
    fig, grid = _subplots(1, 3, (13, 3.4))
    axes = grid[0]
    styles = scheme_styles(curves)
    for name, curve in curves.items():
        label, colour = styles[name]
        if curve.get("game_cost"):
            J = np.asarray(curve["game_cost"], dtype=float)
            axes[0].plot(np.arange(1, J.size + 1), J, color=colour, label=label)
        if curve.get("validation"):
            axes[1].plot(curve["validation_step"], curve["validation"], color=colour, marker=".", label=label)
        if curve.get("loss"):
            axes[2].semilogy(np.arange(1, len(curve["loss"]) + 1), curve["loss"], color=colour, label=label)
    if len(pretrain):
        axes[2].semilogy(np.arange(1, len(pretrain) + 1), pretrain, color="0.3", label="pre-training")
    for ax, title, xlabel in ((axes[0], r"game cost $\mathcal{J}$ (training batch)", "step"),
                              (axes[1], "validation score (model selection)", "step"),
                              (axes[2], "MSE training loss (normalised)", "epoch")):
        ax.set_title(title)
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # a run without a game has no game curve
            ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    _save(fig, path)
