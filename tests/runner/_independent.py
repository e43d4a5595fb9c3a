"""An independent recomputation of the runner's per-sample costs, for tests.

Nothing here calls the runner's evaluation, the library's controllers or its cost code: the
MPC is solved by cvxpy (Clarabel) from the controller section of the run's configuration,
plans are rolled out with a NumPy loop, and the per-sample cost is assembled from design §1:

    cost_i = J^C(û_i) − J^C(u_i) + λf ‖(s_F,i − ŝ_F,i)/σ_F‖²  [− λa ‖(s_H,i − s_H^adv,i)/σ_H‖²]

with û = π(x0, ŝ_F) planned on the forecast, u = π(x0, s_F) on the truth, both scored against
the truth, and σ the training split's per-channel (population) stds when ``game.scale_by_std``.
The perturbation term is included only with ``evaluation.include_perturbation_penalty``.

What *is* taken from the library: the dataset (made by its registered name from the saved
configuration, as a user would) and the trained modules (forecasters, final adversary),
reloaded from the run directory through :func:`load_run` — the one place that knows how a run
stores its weights.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import cvxpy as cp
import numpy as np
import torch
from tensordict import TensorDict

import robustgame as rg

#: The training split's stds below this are replaced by 1, as the datasets' normaliser does
#: (a constant channel normalises to 0); it never matters for the test data sets here.
STD_FLOOR = 1e-8


# -- reloading a run -----------------------------------------------------------------------
class _CheckpointRun:
    """Stand-in for ``robustgame.load_run`` until it exists: modules rebuilt by the runner's
    own builders and loaded from ``checkpoints/latest.pt``."""

    def __init__(self, out: Path) -> None:
        from robustgame.runner.build import build_adversary, build_forecaster, load_data
        from robustgame.configuration.loader import config_from_dict, safe_load

        self._cfg = config_from_dict(safe_load((out / "config.yaml").read_text()))
        self._state = torch.load(out / "checkpoints/latest.pt", weights_only=True)
        self._data = load_data(self._cfg, ("train",))
        self._build_f, self._build_a = build_forecaster, build_adversary

    def forecaster(self, scheme: str) -> torch.nn.Module:
        f = self._build_f(self._cfg, self._data)
        f.load_state_dict(self._state["models"][scheme])
        return f.eval()

    def adversary(self) -> torch.nn.Module:
        a = self._build_a(self._cfg, self._data)
        a.load_state_dict(self._state["left"]["robust"]["adversary"])
        return a.eval()


def load_run(out: str | Path):
    """The finished run in ``out``: ``.forecaster(scheme)`` and ``.adversary()`` (eval mode)."""
    if hasattr(rg, "load_run"):
        return rg.load_run(out)
    return _CheckpointRun(Path(out))


def read_results(out: str | Path) -> dict[str, Any]:
    return json.loads((Path(out) / "results.json").read_text())


# -- data ----------------------------------------------------------------------------------
def _num(v: Any) -> Any:
    """results.json writes ±inf as "inf"/"-inf"; turn them back into floats."""
    if isinstance(v, str) and v in ("inf", "-inf", "+inf"):
        return float(v)
    if isinstance(v, list):
        return [_num(x) for x in v]
    return v


def make_dataset(config: dict[str, Any], **overrides: Any):
    """The run's dataset, made by name from its saved configuration (as the runner does:
    the run's seed unless the section sets one, the run's dtype)."""
    args = dict(config["dataset"])
    name = args.pop("name")
    args.update(overrides)
    args.setdefault("seed", config["seed"])
    return rg.make("dataset", name, dtype=config["dtype"], **args)


def train_stds(ds) -> tuple[np.ndarray, np.ndarray]:
    """σ_H ``[p]`` and σ_F ``[q]``: population stds of the training histories and futures over
    samples and time, computed here from the raw split."""
    train = ds.split("train")
    out = []
    for key in ("history", "future"):
        a = train[key].double().numpy()
        s = a.reshape(-1, a.shape[-1]).std(axis=0)
        out.append(np.where(s < STD_FLOOR, 1.0, s))
    return out[0], out[1]


def condition_split(config: dict[str, Any], condition: str, ds) -> TensorDict | None:
    """The clean test set of a condition: ``original``/``adversarial``/``attack`` → test,
    ``ood``, ``real``, or an ``evaluation.extra`` entry (``{split, dataset: {overrides}}``).
    ``None`` if this module does not know how to rebuild it."""
    if condition in ("original", "adversarial", "attack"):
        return ds.split("test")
    if condition in ("ood", "real"):
        if condition == "real" and config.get("real") is not None:
            return None  # a separately configured real-series dataset: not rebuilt here
        return ds.split(condition)
    extra = (config.get("evaluation") or {}).get("extra") or {}
    if condition in extra:
        spec = extra[condition]
        return make_dataset(config, **dict(spec.get("dataset") or {})).split(spec.get("split", "test"))
    return None


@torch.no_grad()
def forecast(module: torch.nn.Module, history: torch.Tensor) -> np.ndarray:
    """``[N, F, q]`` float64 forecasts of a TensorDict forecaster on histories ``[N, H, p]``."""
    td = TensorDict({module.in_keys[0]: history}, batch_size=[history.shape[0]])
    return module(td).get(module.out_keys[0]).double().numpy()


@torch.no_grad()
def perturb(adversary: torch.nn.Module, history: torch.Tensor) -> torch.Tensor:
    """``history_adv [N, H, p]`` of a TensorDict adversary (same dtype as the input)."""
    td = TensorDict({adversary.in_keys[0]: history}, batch_size=[history.shape[0]])
    return adversary(td).get(adversary.out_keys[0])


# -- the MPC, by cvxpy ------------------------------------------------------------------------
def _sqrt(M: np.ndarray) -> np.ndarray:
    """L with L Lᵀ = M for a PSD M (so eᵀMe = ‖Lᵀe‖², a sum of squares cvxpy accepts)."""
    w, V = np.linalg.eigh(M)
    return V * np.sqrt(np.clip(w, 0.0, None))


class Problem:
    """design §1's MPC from a controller section (A, B, Q, R and optional Qf, C, E, box bounds)."""

    def __init__(self, controller: dict[str, Any], horizon: int) -> None:
        c = {k: _num(v) for k, v in controller.items()}
        self.A, self.B, self.Q, self.R = (np.atleast_2d(np.asarray(c[k], dtype=np.float64)) for k in "ABQR")
        n, m = self.B.shape
        self.C = np.eye(n) if c.get("C") is None else np.atleast_2d(np.asarray(c["C"], dtype=np.float64))
        q = self.C.shape[0]
        self.Qf = self.Q if c.get("Qf") is None else np.atleast_2d(np.asarray(c["Qf"], dtype=np.float64))
        self.E = np.zeros((n, q)) if c.get("E") is None else np.atleast_2d(np.asarray(c["E"], dtype=np.float64))

        def bound(key, size, fill):
            v = c.get(key)
            return np.full(size, fill) if v is None else np.broadcast_to(np.asarray(v, dtype=np.float64).reshape(-1), (size,))

        self.u_min, self.u_max = bound("u_min", m, -np.inf), bound("u_max", m, np.inf)
        self.x_min, self.x_max = bound("x_min", n, -np.inf), bound("x_max", n, np.inf)
        self.F, self.n, self.m, self.q = int(horizon), n, m, q
        self._build()

    def _build(self) -> None:
        F, n, m, q = self.F, self.n, self.m, self.q
        self.x0 = cp.Parameter(n)
        self.ref = cp.Parameter((F, q))
        x, self.u = cp.Variable((F + 1, n)), cp.Variable((F, m))
        LQ, LQf, LR = _sqrt(self.Q), _sqrt(self.Qf), _sqrt(self.R)
        cost, cons = 0, [x[0] == self.x0]
        for t in range(F):
            cons.append(x[t + 1] == self.A @ x[t] + self.B @ self.u[t] + self.E @ self.ref[t])
            for lo, hi, v in ((self.u_min, self.u_max, self.u[t]), (self.x_min, self.x_max, x[t + 1])):
                for j in range(len(lo)):
                    if np.isfinite(lo[j]):
                        cons.append(v[j] >= lo[j])
                    if np.isfinite(hi[j]):
                        cons.append(v[j] <= hi[j])
            L = LQf if t == F - 1 else LQ
            cost += cp.sum_squares(L.T @ (self.C @ x[t + 1] - self.ref[t])) + cp.sum_squares(LR.T @ self.u[t])
        self.prob = cp.Problem(cp.Minimize(cost), cons)

    def plan(self, x0: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Optimal controls ``[F, m]`` for one row (x0 ``[n]``, reference ``[F, q]``)."""
        self.x0.value = np.asarray(x0, dtype=np.float64)
        self.ref.value = np.asarray(reference, dtype=np.float64)
        self.prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11, tol_ktratio=1e-9)
        if self.prob.status != cp.OPTIMAL:
            raise AssertionError(f"cvxpy could not solve the reference MPC: {self.prob.status}")
        u = self.u.value
        # Clarabel is an interior-point method: it stops a hair inside the box; clip to it
        return np.clip(u, self.u_min, self.u_max)

    def control_cost(self, u: np.ndarray, x0: np.ndarray, future: np.ndarray) -> float:
        """J^C(u; x0, s_F) by an explicit loop: roll u out against the truth and score it."""
        x, total = np.asarray(x0, dtype=np.float64), 0.0
        for t in range(self.F):
            x = self.A @ x + self.B @ u[t] + self.E @ future[t]
            e = self.C @ x - future[t]
            total += e @ (self.Qf if t == self.F - 1 else self.Q) @ e + u[t] @ self.R @ u[t]
        return float(total)


# -- the per-sample cost ------------------------------------------------------------------------
class Recompute:
    """Per-sample costs of a finished run, recomputed from its files (see the module doc)."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self.results = read_results(out)
        self.config = self.results["config"]
        self.run = load_run(out)
        self.ds = make_dataset(self.config)
        self.problem = Problem(self.config["controller"], self.ds.info.horizon)
        scale = self.config["game"].get("scale_by_std", True)
        sh, sf = train_stds(self.ds)
        self.sigma_h = sh if scale else np.ones_like(sh)
        self.sigma_f = sf if scale else np.ones_like(sf)
        self._truth: dict[str, np.ndarray] = {}
        self._splits: dict[str, TensorDict | None] = {}

    def split(self, condition: str) -> TensorDict | None:
        if condition not in self._splits:
            self._splits[condition] = condition_split(self.config, condition, self.ds)
        return self._splits[condition]

    def truth_plan_costs(self, condition: str) -> np.ndarray:
        """J^C(u_i) ``[N]`` of the plans made on the truth (cached per test set)."""
        key = "test" if condition in ("original", "adversarial", "attack") else condition
        if key not in self._truth:
            td = self.split(condition)
            x0, fut = td["x0"].double().numpy(), td["future"].double().numpy()
            self._truth[key] = np.array([self.problem.control_cost(self.problem.plan(x0[i], fut[i]), x0[i], fut[i])
                                         for i in range(len(x0))])
        return self._truth[key]

    def terms(self, condition: str, forecaster: torch.nn.Module, history_adv: torch.Tensor | None = None
              ) -> dict[str, np.ndarray]:
        """``{"regret", "forecast_penalty", "perturbation_penalty", "cost"}`` ``[N]`` of one
        forecaster on one condition; ``history_adv`` replaces the clean histories (attacks)."""
        td = self.split(condition)
        clean = td["history"]
        hist = clean if history_adv is None else history_adv
        fc = forecast(forecaster, hist)
        x0, fut = td["x0"].double().numpy(), td["future"].double().numpy()
        hat = np.array([self.problem.control_cost(self.problem.plan(x0[i], fc[i]), x0[i], fut[i])
                        for i in range(len(x0))])
        regret = hat - self.truth_plan_costs(condition)
        fpen = self.config["game"]["lambda_f"] * (((fut - fc) / self.sigma_f) ** 2).reshape(len(x0), -1).sum(1)
        d = (clean.double().numpy() - hist.double().numpy()) / self.sigma_h
        ppen = -self.config["game"]["lambda_a"] * (d ** 2).reshape(len(x0), -1).sum(1)
        cost = regret + fpen
        if self.config["evaluation"].get("include_perturbation_penalty", False):
            cost = cost + ppen
        return {"regret": regret, "forecast_penalty": fpen, "perturbation_penalty": ppen, "cost": cost}


def tolerance(reported: np.ndarray) -> np.ndarray:
    """Per-sample absolute tolerance ``[N]`` for reported vs recomputed costs: 1e-4 + 4e-6·|cost|.

    The run computes in float32 (ε = 6e-8). Its J^C are sums over F ≈ 25 steps of squared
    tracking errors of up to ~10 (the ARIMA state climbs from x0 = 1 to the series' level), so
    each is ~1e2–1e3 with a rounding error of ~ε·1e3 ≈ 6e-5, and the regret is a difference of
    two of them: hence the absolute part. The λf term grows with the cost and is rounded
    relative to it over some 50 operations, ~50·ε ≈ 3e-6: hence the relative part. Clarabel's
    solution (gaps 1e-11) and the runner's exact active-set MPC agree far below both. Measured
    on the tiny runs: the largest error is 6 % of this tolerance, while the effects these tests
    look for (another scheme's weights, a dropped term, clean "attacked" histories) exceed it
    by factors of 30 to 10⁵.
    """
    return 1e-4 + 4e-6 * np.abs(np.asarray(reported, dtype=np.float64))


def is_finite_list(v) -> bool:
    return all(isinstance(x, float) and math.isfinite(x) for x in v)
