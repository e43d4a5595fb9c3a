"""costs.png: box plots of the per-sample costs, log scale where skewed; a colour per scheme."""

from __future__ import annotations

import matplotlib.colors as mcolors
import numpy as np
import pytest

from robustgame.results import figures as plots


def _schemes(names, conditions, draw):
    out = {}
    for i, s in enumerate(names):
        out[s] = {}
        for c in conditions:
            x = draw(i)
            out[s][c] = {"mean": float(x.mean()), "ci95": [float(x.mean()) - 0.1, float(x.mean()) + 0.1],
                         "per_sample": x.tolist()}
    return out


def test_box_plot_medians_and_log_scale_for_skewed_costs(tmp_path):
    rng = np.random.default_rng(0)
    names = ["original", "data_added", "random", "robust", "robust_pgd", "oracle"]
    schemes = _schemes(names, ["original", "attack"], lambda i: rng.lognormal(np.log(1 + i), 1.5, 300))
    drawn = plots.plot_costs(schemes, tmp_path / "costs.png", title="t")
    assert (tmp_path / "costs.png").stat().st_size > 10_000
    for cond in ("original", "attack"):
        assert drawn[cond]["scale"] == "log"
        for s in names:
            assert drawn[cond]["medians"][s] == pytest.approx(np.median(schemes[s][cond]["per_sample"]))


def test_scale_follows_the_data():
    rng = np.random.default_rng(1)
    assert plots.cost_scale([rng.normal(10, 1, 200)]) == "linear"
    assert plots.cost_scale([rng.lognormal(0, 2, 200)]) == "log"
    assert plots.cost_scale([np.r_[0.0, rng.lognormal(0, 2, 200)]]) == "symlog"  # a zero cost: no plain log


def test_every_scheme_gets_its_own_colour_and_unknown_names_still_plot(tmp_path):
    names = ["original", "data_added", "random", "robust", "robust_pgd", "oracle", "my_plugin", "other_new"]
    styles = plots.scheme_styles(names)
    rgb = [mcolors.to_rgb(styles[n][1]) for n in names]
    assert len(set(rgb)) == len(names)
    assert styles["robust_pgd"][0] == "Robust (PGD)" and styles["oracle"][0] == "Oracle"
    assert plots.condition_label("attack") == "Fresh attack" and plots.condition_label("closed_loop") == "Closed loop"
    assert plots.condition_label("some_new_condition") == "some_new_condition"  # an extra set's own name
    rng = np.random.default_rng(2)
    schemes = _schemes(names, ["original", "some_new_condition"], lambda i: rng.normal(5, 1, 50))
    for kind in ("box", "violin", "bar"):
        drawn = plots.plot_costs(schemes, tmp_path / f"{kind}.png", kind=kind)
        assert set(drawn) == {"original", "some_new_condition"}
    with pytest.raises(ValueError, match="kind"):
        plots.plot_costs(schemes, tmp_path / "x.png", kind="pie")


def test_other_cars_history_is_unlike_every_scheme(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    K, H, F = 1, 5, 4
    names = ["px", "py", "vx", "vy", "other_px", "other_py", "other_vx", "other_vy"]
    hist, fut = np.zeros((K, H, 8)), np.zeros((K, F, 4))
    hist[..., 4] = np.arange(H)
    fc = {s: fut + 1 for s in ("original", "random", "robust", "data_added")}
    lines = []
    real_close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: lines.extend(fig.axes[0].get_lines()) or real_close(fig))
    plots.plot_trajectories(hist, fut, fc, {s: np.ones(K) for s in fc}, tmp_path / "t.png", names)
    by_label = {ln.get_label(): ln for ln in lines}
    other = by_label["other history"]
    added = next(ln for lab, ln in by_label.items() if lab.startswith("Data Added"))
    assert other.get_linestyle() != added.get_linestyle()
    builtin = plots.scheme_styles(["original", "data_added", "random", "robust", "robust_pgd", "robust_pgd_added",
                                   "oracle"])
    assert mcolors.to_rgb(other.get_color()) not in {mcolors.to_rgb(c) for _, c in builtin.values()}
