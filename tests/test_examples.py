"""Every gallery example runs at a tiny size, and what it shows is checked independently.

Each test runs one script of ``examples/`` with ``ROBUSTGAME_EXAMPLE_SIZE=tiny`` (the
examples shrink themselves) and then checks the quantities the script computed and plotted
against a computation of its own: a cvxpy solve of the same MPC, a NumPy rollout of the
control cost, the closed form of gradient play on a quadratic game, scipy's Wilcoxon test.
So the gallery can neither crash nor quietly show wrong numbers.
"""

from __future__ import annotations

import math
import runpy
import tempfile
from pathlib import Path

import cvxpy as cp
import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from scipy import stats  # noqa: E402

import robustgame as rg  # noqa: E402
from robustgame import keys  # noqa: E402
from robustgame.registry import REGISTRY  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TESTED = {
    "01_compose_by_name.py",
    "02_custom_forecaster.py",
    "03_solvers_phase_portrait.py",
    "04_mpc_gradients.py",
    "05_arima_reproduction.py",
    "06_lane_change_road.py",
    "07_residual_prior.py",  # tested in tests/forecasters/test_residual_example.py
    "08_own_data.py",  # tested in tests/datasets/test_own_data.py
    "09_closed_loop.py",
}


@pytest.fixture
def run_example(monkeypatch, tmp_path):
    """Run ``examples/NAME`` at the tiny size; returns the script's globals."""
    monkeypatch.setenv("ROBUSTGAME_EXAMPLE_SIZE", "tiny")
    monkeypatch.setenv("ROBUSTGAME_CACHE", str(tmp_path / "cache"))  # lane-change trials never touch ~/.cache
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # run directories made with mkdtemp land here
    monkeypatch.setattr(plt, "show", lambda *args, **kwargs: None)

    def run(name: str) -> dict:
        try:
            return runpy.run_path(str(EXAMPLES / name), run_name="__main__")
        finally:
            plt.close("all")

    return run


def test_every_example_is_tested():
    assert {p.name for p in EXAMPLES.glob("[0-9][0-9]_*.py")} == TESTED


# -- independent references ----------------------------------------------------------------
def rollout_cost(A, B, Q, R, u, x0, future) -> np.ndarray:
    """J^C per row by an explicit NumPy loop: x_{t+1} = A x_t + B u_t, Σ_{t=1..F} e_tᵀQe_t + Σ u_tᵀRu_t."""
    A, B, Q, R = (np.asarray(M, dtype=np.float64) for M in (A, B, Q, R))
    u, x0, future = (np.asarray(t.detach().double() if torch.is_tensor(t) else t) for t in (u, x0, future))
    out = np.zeros(u.shape[0])
    for i in range(u.shape[0]):
        x = x0[i]
        for t in range(u.shape[1]):
            x = A @ x + B @ u[i, t]
            e = x - future[i, t]
            out[i] += e @ Q @ e + u[i, t] @ R @ u[i, t]
    return out


def cvxpy_mpc(A, B, Q, R, x0, reference, u_min, u_max, x_min=None, x_max=None) -> np.ndarray:
    """The controls of design §1's MPC for one row, from cvxpy (Clarabel) directly."""
    A, B, Q, R = (np.asarray(M, dtype=np.float64) for M in (A, B, Q, R))
    F, n, m = reference.shape[0], A.shape[0], B.shape[1]
    x, u = cp.Variable((F + 1, n)), cp.Variable((F, m))
    cost, cons = 0, [x[0] == np.asarray(x0, dtype=np.float64)]
    for t in range(F):
        cons += [x[t + 1] == A @ x[t] + B @ u[t], u[t] >= u_min, u[t] <= u_max]
        if x_min is not None:
            cons += [x[t + 1] >= x_min, x[t + 1] <= x_max]
        cost += cp.quad_form(x[t + 1] - reference[t], Q) + cp.quad_form(u[t], R)
    cp.Problem(cp.Minimize(cost), cons).solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12,
                                              tol_feas=1e-12)
    return u.value


# -- the examples --------------------------------------------------------------------------
def test_01_game_cost_matches_an_independent_computation(run_example):
    g = run_example("01_compose_by_name.py")
    batch, out, forecaster = g["batch"], g["out"], g["forecaster"]
    ctrl = g["controller"]
    x0, future, forecast = batch[keys.X0], batch[keys.FUTURE], forecaster.predict(batch[keys.HISTORY]).detach()
    _, u_hat = ctrl.solve(x0, forecast)
    _, u_true = ctrl.solve(x0, future)
    # the controls are optimal: cvxpy solves the same problems for a few rows
    for i in range(3):
        for ref, u in ((forecast, u_hat), (future, u_true)):
            ref_u = cvxpy_mpc([[1.0]], [[-1.0]], [[1.0]], [[1.0]], x0[i].numpy(), ref[i].double().numpy(), -1.0, 1.0)
            np.testing.assert_allclose(u[i].double().numpy(), ref_u, atol=2e-4)
    regret = rollout_cost([[1.0]], [[-1.0]], [[1.0]], [[1.0]], u_hat, x0, future) - \
        rollout_cost([[1.0]], [[-1.0]], [[1.0]], [[1.0]], u_true, x0, future)
    std = np.asarray(g["stats"]["future_std"])
    penalty = 2.0 * (((future - forecast).double().numpy() / std) ** 2).reshape(len(batch), -1).sum(1)
    assert g["J"] == pytest.approx(float(np.mean(regret + penalty)), rel=1e-4)
    np.testing.assert_allclose(out[keys.REGRET].detach().double().numpy(), regret, rtol=1e-4, atol=1e-4)
    assert (regret > -1e-4).all()


def test_02_custom_forecaster_is_registered_and_trained(run_example):
    try:
        g = run_example("02_custom_forecaster.py")
        cls = g["LinearForecaster"]
        assert REGISTRY.spec("forecaster", "linear_ar").factory is cls
        assert isinstance(g["forecaster"], cls) and "linear_ar" in rg.available("forecaster")
        # pre-training lowered the MSE; every game step was logged with finite numbers
        assert g["mse_log"][-1] < 0.5 * g["mse_log"][0]
        assert len(g["game_log"]) == g["GAME_STEPS"]
        assert all(math.isfinite(v) for row in g["game_log"] for v in row.values())
        # the adversary touched only the added rows, and the players moved
        robust_set = g["robust_set"]
        with torch.no_grad():
            out = g["game"](robust_set)
        clean = ~robust_set[keys.ADV_MASK]
        assert torch.equal(out[keys.HISTORY_ADV][clean], robust_set[keys.HISTORY][clean])
        assert (out[keys.HISTORY_ADV][~clean] != robust_set[keys.HISTORY][~clean]).any()
        # the reported clean OoD cost of the robust forecaster, recomputed with a NumPy rollout
        ood, ctrl, model = g["ood"], g["controller"], g["forecaster"]
        with torch.no_grad():
            forecast = model.predict(ood[keys.HISTORY])
            _, u_hat = ctrl.solve(ood[keys.X0], forecast)
            _, u_true = ctrl.solve(ood[keys.X0], ood[keys.FUTURE])
        mats = ([[1.0]], [[-1.0]], [[1.0]], [[1.0]])
        regret = rollout_cost(*mats, u_hat, ood[keys.X0], ood[keys.FUTURE]) - \
            rollout_cost(*mats, u_true, ood[keys.X0], ood[keys.FUTURE])
        std = np.asarray(g["stats"]["future_std"])
        pen = 2.0 * (((ood[keys.FUTURE] - forecast).double().numpy() / std) ** 2).reshape(len(ood), -1).sum(1)
        assert g["costs"]["robust"]["ood"] == pytest.approx(float(np.mean(regret + pen)), rel=1e-4)
    finally:
        REGISTRY.unregister("forecaster", "linear_ar")


def test_03_gda_follows_its_closed_form_and_ftr_converges(run_example):
    g = run_example("03_solvers_phase_portrait.py")
    lr, steps, start = g["LR"], g["STEPS"], np.array(g["START"])
    # simultaneous GDA on f = −3x² − y² + 4xy is z ← (I + ηM) z with M = [[6, −4], [4, −2]]
    step = np.eye(2) + lr * np.array([[6.0, -4.0], [4.0, -2.0]])
    expected = [start]
    for _ in range(steps):
        expected.append(step @ expected[-1])
    np.testing.assert_allclose(g["trajectories"]["simultaneous_gda"], np.array(expected), rtol=1e-10, atol=1e-12)
    assert np.linalg.norm(expected[-1]) > 10 * np.linalg.norm(start)  # repelled
    assert np.linalg.norm(g["trajectories"]["follow_the_ridge"][-1]) < 0.05 * np.linalg.norm(start)
    # the report's curvature is the game's: H_xx = −6, H_yy = −2, Schur complement −6 + 16/2 = 2
    report = g["report"]
    assert report.hess_min_eig == pytest.approx(-6.0, abs=1e-8)
    assert report.hess_max_eig == pytest.approx(-2.0, abs=1e-8)
    assert report.schur_min_eig == pytest.approx(2.0, abs=1e-8)
    assert not report.is_local_nash


def test_04_mpc_plan_and_gradients(run_example):
    g = run_example("04_mpc_gradients.py")
    assert all(r.passed for r in g["results"].values()), {k: str(r) for k, r in g["results"].items()}
    p = g["problem"]
    for i in range(g["N"]):
        u_ref = cvxpy_mpc(p["A"], p["B"], p["Q"], p["R"], g["x0"][i].numpy(), g["reference"][i].numpy(),
                          np.array(p["u_min"]), np.array(p["u_max"]))
        np.testing.assert_allclose(g["u"][i].detach().numpy(), u_ref, atol=1e-5)
    # a saturated first control does not move with the reference
    u0 = g["u"][:, 0, 1].detach()
    saturated = (u0.abs() > 2.5 - 1e-9)
    assert saturated.any() and (~saturated).any()
    assert g["sensitivity"][saturated].abs().max() < 1e-10
    assert g["sensitivity"][~saturated].abs().amax(1).min() > 1e-3


def test_05_runner_results_are_consistent(run_example):
    g = run_example("05_arima_reproduction.py")
    results, out_dir = g["results"], g["out_dir"]
    for name in ("results.json", "table.md", "costs.png", "trajectories.png", "training.png"):
        assert (out_dir / name).is_file(), name
    assert set(results["schemes"]) == {"original", "data_added", "random", "robust", "robust_pgd"}
    for scheme, row in results["schemes"].items():
        assert set(row) == {"original", "ood", "adversarial", "attack"}
        for cond, entry in row.items():
            a = np.asarray(entry["per_sample"])
            assert len(a) == 16 and np.isfinite(a).all()
            assert entry["mean"] == pytest.approx(a.mean(), rel=1e-12)
            assert entry["ci95"][0] <= entry["mean"] <= entry["ci95"][1]
    robust = results["schemes"]["robust"]
    for base in ("original", "data_added", "random"):
        for cond in robust:
            r = np.asarray(robust[cond]["per_sample"])
            b = np.asarray(results["schemes"][base][cond]["per_sample"])
            assert results["improvement_pct"][base][cond] == pytest.approx(100 * (b.mean() - r.mean()) / abs(b.mean()))
            p = 1.0 if np.all(r == b) else stats.wilcoxon(r, b).pvalue
            assert results["wilcoxon_p"][base][cond] == pytest.approx(p, rel=1e-9)
    assert g["p_scipy"] == pytest.approx(results["wilcoxon_p"]["random"]["ood"], rel=1e-9)
    # the fresh attack raises every scheme's cost above its clean one
    for scheme, row in results["schemes"].items():
        assert row["attack"]["mean"] > row["original"]["mean"], scheme
    pgd = results["comparisons"]["robust_pgd"]
    r = np.asarray(results["schemes"]["robust_pgd"]["attack"]["per_sample"])
    b = np.asarray(results["schemes"]["original"]["attack"]["per_sample"])
    assert pgd["original"]["attack"]["wilcoxon_p"] == pytest.approx(stats.wilcoxon(r, b).pvalue, rel=1e-9)
    # the gains it plots (robust_pgd's, the loop's last): central differences of the forecaster
    f, x = g["run"].forecaster("robust_pgd"), g["ood_history"].double()
    f = f.double()
    eps, fd = 1e-6, torch.zeros(x.shape[:2], dtype=torch.float64)
    for step in range(x.shape[1]):
        up, down = x.clone(), x.clone()
        up[:, step, 0] += eps
        down[:, step, 0] -= eps
        with torch.no_grad():
            fd[:, step] = (f.predict(up)[:, :5, 0].mean(1) - f.predict(down)[:, :5, 0].mean(1)) / (2 * eps)
    torch.testing.assert_close(g["g"].weights.double(), fd, rtol=1e-3, atol=1e-5)
    plotted = g["ax"].get_lines()[2].get_ydata()
    np.testing.assert_allclose(plotted, fd.mean(0).numpy(), rtol=1e-3, atol=1e-5)


def test_06_lane_change_plans_are_consistent(run_example):
    g = run_example("06_lane_change_road.py")
    test, forecast, x_plan, u_plan = g["test"], g["forecast"], g["x_plan"], g["u_plan"]
    assert test[keys.HISTORY].shape == (g["N_TEST"], 20, 8) and forecast.shape == (g["N_TEST"], 20, 4)
    assert g["losses"][-1] < g["losses"][0]
    torch.testing.assert_close(forecast, g["forecaster"].predict(test[keys.HISTORY]).detach())
    torch.testing.assert_close(x_plan[:, 0], test[keys.X0])
    assert (u_plan >= torch.tensor([-6.0, -4.0]) - 1e-5).all() and (u_plan <= torch.tensor([3.0, 4.0]) + 1e-5).all()
    # the costs it prints, recomputed with a NumPy rollout; planning on the truth is never worse
    A, B = g["A"], g["B"]
    on_forecast = rollout_cost(A, B, np.eye(4), np.eye(2), u_plan, test[keys.X0], test[keys.FUTURE])
    on_truth = rollout_cost(A, B, np.eye(4), np.eye(2), g["u_true"], test[keys.X0], test[keys.FUTURE])
    np.testing.assert_allclose(g["cost_forecast_plan"].double().numpy(), on_forecast, rtol=1e-4)
    assert (on_forecast >= on_truth - 1e-3).all()


def test_09_closed_loop_costs_are_the_episodes(run_example):
    g = run_example("09_closed_loop.py")
    H, F, K, series = g["H"], g["F"], g["K"], g["series"]
    s = series["series"][..., 0].double().numpy()
    assert g["mse_log"][-1] < 0.2 * g["mse_log"][0]
    for name, td in g["rollouts"].items():
        # a NumPy replay of the applied controls: x_{k+1} = x_k − u_k, cost Σ (x_{k+1} − s_{H+k})² + u_k²
        u = td["action"][..., 0].numpy()
        assert (np.abs(u) <= 1 + 1e-6).all()
        x = series["x0"][:, 0].double().numpy().copy()
        cost = np.zeros(len(x))
        for k in range(K):
            x = x - u[:, k]
            cost += (x - s[:, H + k]) ** 2 + u[:, k] ** 2
        np.testing.assert_allclose(td["next", keys.X0][:, -1, 0].numpy(), x, rtol=1e-12)
        np.testing.assert_allclose(g["closed_loop"]["test"][name].numpy(), cost, rtol=1e-9)
        # planning on the truth is the best open-loop plan
        assert (g["open_loop"]["test"][name] >= g["open_loop"]["test"]["perfect"] - 1e-6).all()
    # the perfect forecaster's first control is cvxpy's plan on the true future
    u0 = g["rollouts"]["perfect"]["action"][:, 0, 0].numpy()
    for i in range(2):
        ref = cvxpy_mpc([[1.0]], [[-1.0]], [[1.0]], [[1.0]], series["x0"][i].double().numpy(), s[i, H:H + F, None],
                        -1.0, 1.0, np.array([-2.0]), np.array([12.0]))
        assert u0[i] == pytest.approx(ref[0, 0], abs=1e-5)


# -- the documentation's code blocks ----------------------------------------------------------
DOCS = EXAMPLES.parent / "docs"
#: pages whose ``.. code-block:: python`` blocks run as one script (the others show commands
#: that start long runs)
RUNNABLE_PAGES = ["getting_started.rst", "howto/plugin.rst", "howto/controller.rst", "howto/dataset.rst",
                  "howto/closed_loop.rst", "howto/deploy.rst", "howto/inner_max.rst", "howto/residual.rst",
                  "howto/scheme.rst", "howto/condition.rst"]


def python_blocks(text: str) -> list[str]:
    """The bodies of the ``.. code-block:: python`` directives of a reST page, dedented."""
    blocks, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        if lines[i].strip() == ".. code-block:: python":
            i += 1
            body = []
            while i < len(lines) and (not lines[i].strip() or lines[i].startswith("   ")):
                body.append(lines[i][3:])
                i += 1
            blocks.append("\n".join(body).strip("\n"))
        else:
            i += 1
    return blocks


@pytest.mark.parametrize("page", RUNNABLE_PAGES)
def test_documentation_code_runs(page, monkeypatch, tmp_path):
    monkeypatch.setenv("ROBUSTGAME_CACHE", str(tmp_path / "cache"))
    blocks = python_blocks((DOCS / page).read_text())
    assert blocks, f"{page} has no python code blocks"
    before = REGISTRY.available()
    try:
        exec(compile("\n\n".join(blocks), str(DOCS / page), "exec"), {"__name__": "__docs__"})
    finally:
        for kind, names in REGISTRY.available().items():
            for name in set(names) - set(before[kind]):
                REGISTRY.unregister(kind, name)


def test_docstring_math_is_escaped_for_sphinx():
    """docs/_ext/plain_math.py: |x| becomes text, literals and literal blocks stay as written."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("plain_math", DOCS / "_ext" / "plain_math.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    lines = ["the component ``name`` of ``kind``", "plain ``nn.Module``s", "|α| < 1, ``|y|``", "Example::", "",
             "    a |b|", "", ">>> abs(-1) | 0", "", "after |z|"]
    module.fix_lines(lines)
    assert lines == ["the component ``name`` of ``kind``", "plain ``nn.Module``\\ s", "\\|α\\| < 1, ``|y|``",
                     "Example::", "", "    a |b|", "", ">>> abs(-1) | 0", "", "after \\|z\\|"]
