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


def _capture(monkeypatch) -> list:
    """The figures the next plot_* calls save."""
    figs: list = []
    real = plots._save
    monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig) or real(fig, path))
    return figs


def test_other_cars_history_is_unlike_every_scheme(tmp_path, monkeypatch):
    K, H, F = 1, 5, 4
    names = ["px", "py", "vx", "vy", "other_px", "other_py", "other_vx", "other_vy"]
    hist, fut = np.zeros((K, H, 8)), np.zeros((K, F, 4))
    hist[..., 4] = np.arange(H)
    fc = {s: fut + 1 for s in ("original", "random", "robust", "data_added")}
    figs = _capture(monkeypatch)
    plots.plot_trajectories(hist, fut, fc, {s: np.ones(K) for s in fc}, tmp_path / "t.png", names)
    lines = figs[0].axes[0].get_lines()
    by_label = {ln.get_label(): ln for ln in lines}
    other = by_label["other history"]
    added = next(ln for lab, ln in by_label.items() if lab.startswith("Data Added"))
    assert other.get_linestyle() != added.get_linestyle()
    builtin = plots.scheme_styles(["original", "data_added", "random", "robust", "robust_pgd", "robust_pgd_added",
                                   "oracle"])
    assert mcolors.to_rgb(other.get_color()) not in {mcolors.to_rgb(c) for _, c in builtin.values()}


def test_cost_panels_wrap_and_a_configuration_picks_the_conditions(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    conditions = [f"c{i}" for i in range(9)]
    schemes = _schemes(["original", "robust"], conditions, lambda i: rng.normal(5, 1, 40))
    figs = _capture(monkeypatch)
    plots.plot_costs(schemes, tmp_path / "costs.png")
    axes = figs[-1].axes
    assert len(axes) == 9
    rows = sorted({round(ax.get_position().y0, 3) for ax in axes})
    assert len(rows) == 3  # 4 + 4 + 1, not one row of nine
    per_row = [sum(round(ax.get_position().y0, 3) == y for ax in axes) for y in rows]
    assert max(per_row) <= plots.PANELS_PER_ROW
    drawn = plots.plot_costs(schemes, tmp_path / "two.png", conditions=["c5", "c1"])
    assert list(drawn) == ["c5", "c1"] and [ax.get_title() for ax in figs[-1].axes] == ["c5", "c1"]
    with pytest.raises(ValueError, match=r"\['nope'\] are not in the results"):
        plots.plot_costs(schemes, tmp_path / "x.png", conditions=["nope"])


def test_differences_are_paired_per_example(tmp_path):
    base = np.linspace(1.0, 10.0, 50)
    schemes = {"original": {"ood": {"mean": 5.5, "ci95": [5, 6], "per_sample": base.tolist()}},
               "robust_pgd": {"ood": {"mean": 5.0, "ci95": [4, 6], "per_sample": (base - 0.5).tolist()}},
               "oracle": {"ood": {"mean": 1.0, "ci95": [0, 2], "per_sample": np.ones(50).tolist()}}}
    roles = {"original": "baseline", "robust_pgd": "robust", "oracle": "reference"}
    drawn = plots.plot_differences(schemes, roles, tmp_path / "differences.png")
    (pair,) = drawn["ood"]  # robust minus each baseline; the reference scheme is no baseline
    assert pair == "Robust (PGD) − Original"
    # paired: every example is 0.5 better, although the two boxes of costs.png overlap almost wholly
    assert drawn["ood"][pair]["median"] == pytest.approx(-0.5) and drawn["ood"][pair]["share_below_zero"] == 1.0
    assert (tmp_path / "differences.png").stat().st_size > 5_000
    assert plots.plot_differences(schemes, {"original": "baseline"}, tmp_path / "none.png") == {}
    assert not (tmp_path / "none.png").exists()


def test_the_trajectory_legend_sits_outside_the_data_and_names_the_reported_cost(tmp_path, monkeypatch):
    K, H, F = 2, 6, 5
    hist, fut = np.zeros((K, H, 1)), np.ones((K, F, 1))
    fc = {"original": fut + 0.1, "robust": fut - 0.1}
    figs = _capture(monkeypatch)
    plots.plot_trajectories(hist, fut, fc, {s: np.full(K, 1.25) for s in fc}, tmp_path / "t.png",
                            cost_label="cost (as in the table)")
    fig = figs[0]
    fig.canvas.draw()
    for ax in fig.axes:
        legend = ax.get_legend()
        texts = [t.get_text() for t in legend.get_texts()]
        assert "Original: cost (as in the table)=1.25" in texts and not any("J^C" in t for t in texts)
        box, data = legend.get_window_extent(), ax.get_window_extent()
        assert box.y1 <= data.y0  # below the axes: it covers no line


BACKEND_UNCHANGED = r"""
import sys, matplotlib
matplotlib.use("svg")                       # a notebook's (or any user's) choice
import numpy as np
import robustgame
from robustgame.analysis import load_run    # noqa: F401
from robustgame.results import figures as plots
out = sys.argv[1]
s = {n: {"a": {"mean": 1.0, "ci95": [0.5, 1.5], "per_sample": list(np.arange(1.0, 6.0))}} for n in ("original", "robust")}
plots.plot_costs(s, out + "/c.png")
plots.plot_differences(s, {"original": "baseline", "robust": "robust"}, out + "/d.png")
plots.plot_trajectories(np.zeros((1, 3, 1)), np.ones((1, 2, 1)), {"robust": np.ones((1, 2, 1))}, {"robust": [1.0]},
                        out + "/t.png")
plots.plot_training({"robust": {"game_cost": [1.0, 0.5]}}, [1.0, 0.5], out + "/tr.png")
print(matplotlib.get_backend(), "matplotlib.pyplot" in sys.modules)
"""


def test_robustgame_leaves_the_matplotlib_backend_alone(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(plots.__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(root), "MPLBACKEND": ""}
    out = subprocess.run([sys.executable, "-c", BACKEND_UNCHANGED, str(tmp_path)], capture_output=True, text=True,
                         env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["svg", "False"]  # the user's backend, and no pyplot state of ours
    assert all((tmp_path / f).stat().st_size > 1000 for f in ("c.png", "d.png", "t.png", "tr.png"))


def test_a_run_draws_the_configured_conditions_and_the_reported_cost(tmp_path, tiny, monkeypatch):
    from robustgame.runner import run_experiment

    calls: dict = {}
    for name in ("plot_costs", "plot_differences", "plot_trajectories"):
        real = getattr(plots, name)
        monkeypatch.setattr(plots, name, lambda *a, _real=real, _name=name, **k: calls.setdefault(_name, (a, k))
                            and _real(*a, **k))
    cfg = tiny("schemes.run=[original, robust]", "evaluation.conditions=[original, ood]", "evaluation.extra={}",
               "equilibrium.enabled=false", "evaluation.figure_conditions=[ood]")
    results = run_experiment(cfg, tmp_path / "run", progress=False)
    assert calls["plot_costs"][1]["conditions"] == ["ood"] and calls["plot_differences"][1]["conditions"] == ["ood"]
    assert (tmp_path / "run" / "differences.png").is_file()
    args, kwargs = calls["plot_trajectories"]
    costs = args[3]
    assert kwargs["cost_label"] == "overall cost"
    for scheme, per_example in costs.items():  # each drawn example's cost is one of the table's OoD costs
        table = np.asarray(results["schemes"][scheme]["ood"]["per_sample"])
        for c in per_example:
            assert np.isclose(table, c, rtol=1e-5, atol=1e-8).any(), (scheme, c)
