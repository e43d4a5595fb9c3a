"""Benchmark of one outer step of the game at paper size, broken into controller, networks and rest.

Experiments (sizes and components from the configurations; data drawn here, not the cached
datasets, since only shapes and the share of active bounds matter for timing):

* ``arima``: ``configs/arima.yaml``; N = n_train + n_extra = 8000 (the robust scheme's game),
  MLP forecaster and adversary (hidden 64), the config's ``mpc_native`` (F = 25, |u| ≤ 1,
  x ∈ [−2, 12]); ARMA(1,1) series as in the dataset, x0 = 1.
* ``lane_change``: ``configs/lane_change.yaml``; N = 1000, MLPs (hidden 128), the config's
  ``mpc_native`` (double integrator, F = 20); lane changes with speed changes.
* ``robot`` (robot scale, not a paper experiment): six decoupled double integrators (n = 12,
  m = 6, F = 50, |u| ≤ 1; ``benchmark_problems.robot_problem``), N = 256, H = 25, the lane
  change's players and game weights (MLPs, hidden 128, box 0.3 σ_H on every channel); the
  histories are random walks of the twelve states, x0 ~ 3·N(0, 1), so a bound binds on every
  row. Only the robust_pgd step (K = 7 (pgd)) is timed.

One outer step:

* K = 0: alternating Adam, the paper's solver: a forecaster step, then an adversary step (two
  𝒥 forward + backward passes, two controller calls);
* K = 7: seven projected sign-gradient ascent steps on a per-sample history perturbation δ
  (|δ| ≤ bound · std, step 2.5 · bound / K) followed by one forecaster step at δ: eight 𝒥
  passes, eight controller calls.
* K = 7 (pgd): the ``robust_pgd`` scheme's outer step as the runner takes it: ``GameCost`` with
  the library's per-sample ``pgd`` adversary (7 adaptive sign steps from a random start, δ = 0
  scored too: nine 𝒥 passes, seven with a backward) on every row, then one forecaster step at
  δ*. Its networks column is K = 7's.

Each step is timed with the config's controller (``mpc_native``), with the unconstrained closed
form (``lq_tracking``, the bound on what any MPC can cost) and with a free controller (a zero
plan: no controller work). The breakdown is: controller = step − step with the free controller;
networks = the same passes through the forecaster (and adversary) alone; rest = step with the
free controller − networks (penalties, plan costs, GameCost, optimiser). Medians and spread
(min–max) over ``--repeats`` steps after two warm-ups. The controller alone is also timed per
call (forward + backward, references that move a little between calls), and steady timings at
1 and 2 torch threads show the effect of threads on a shared machine.

Usage::

    python benchmarks/game.py             # the three experiments (a few minutes idle)
    python benchmarks/game.py --quick     # smaller N, 2 repeats: a smoke test
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import yaml
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from robustgame import keys
from robustgame.controllers.base import ControllerBase
from robustgame.costs import GameCost
from robustgame.registry import make

ROOT = Path(__file__).resolve().parents[1]
BOUND_KEYS = ("u_min", "u_max", "x_min", "x_max")
sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchmark_problems import robot_problem  # noqa: E402 - benchmarks/ itself

#: the robot-scale experiment's configuration (no file of its own: only its sizes matter here)
ROBOT_K, ROBOT_F, ROBOT_H = 6, 50, 25
ROBOT_CONFIG: dict[str, Any] = {
    "forecaster": {"hidden_size": 128, "num_layers": 2},
    "adversary": {"hidden_size": 128, "num_layers": 2, "bound": 0.3},
    "controller": {"name": "mpc_native", **{k: v for k, v in robot_problem(ROBOT_K, ROBOT_F).items() if k != "horizon"}},
    "game": {"lambda_f": 10.0, "lambda_a": 10.0},
}


def load_config(name: str) -> dict[str, Any]:
    for folder in (ROOT / "configs", ROOT / "robustgame" / "configs"):
        if (folder / name).exists():
            return yaml.safe_load((folder / name).read_text())
    raise FileNotFoundError(f"{name} not found under configs/ or robustgame/configs/")


# -- data -----------------------------------------------------------------------------------------
def arima_data(N: int, seed: int = 0) -> dict[str, Tensor]:
    from robustgame.datasets.arima import arma11_recursion

    rng = np.random.default_rng(seed)
    mu, alpha, beta = rng.uniform(0, 1, N), rng.uniform(0, 0.9, N), rng.uniform(0, 1, N)
    s = arma11_recursion(mu, alpha, beta, 0.01 * rng.standard_normal((N, 49)), 1.0)
    f32 = torch.float32
    return {"history": torch.tensor(s[:, :25, None], dtype=f32), "future": torch.tensor(s[:, 25:, None], dtype=f32),
            "x0": torch.ones(N, 1, dtype=f32)}


def lane_change_data(N: int, seed: int = 0) -> dict[str, Tensor]:
    g = torch.Generator().manual_seed(seed)
    dt, H, F = 0.1, 20, 20
    v0 = 20 + 10 * torch.rand(N, 1, generator=g)
    lane = 3.5 * torch.randint(0, 2, (N, 1), generator=g).float()
    t_past = -dt * torch.arange(H - 1, -1, -1).float()  # -1.9 .. 0
    ego = torch.stack([v0 * t_past, lane.expand(N, H), v0.expand(N, H), torch.zeros(N, H)], -1)
    ego = ego + 0.05 * torch.randn(N, H, 4, generator=g)  # sensor noise (no constant channel)
    other = ego + torch.tensor([8.0, 0.0, 0.0, 0.0]) + 0.3 * torch.randn(N, H, 4, generator=g)
    vref = v0 + 6 * torch.rand(N, 1, generator=g) - 3
    s = torch.arange(1, F + 1).float() * dt / 2.0
    blend, dblend = 10 * s**3 - 15 * s**4 + 6 * s**5, (30 * s**2 - 60 * s**3 + 30 * s**4) / 2.0
    target = 3.5 - 2 * lane  # the other lane
    t = dt * torch.arange(1, F + 1).float()
    future = torch.stack([vref * t, lane + (target - lane) * blend, vref.expand(N, F), (target - lane) * dblend], -1)
    return {"history": torch.cat([ego, other], -1), "future": future, "x0": ego[:, -1].clone()}


def robot_data(N: int, seed: int = 0) -> dict[str, Tensor]:
    g = torch.Generator().manual_seed(seed)
    n, H, F = 2 * ROBOT_K, ROBOT_H, ROBOT_F
    walk = 0.3 * torch.randn(N, H + F, n, generator=g).cumsum(1)
    return {"history": walk[:, :H].contiguous(), "future": walk[:, H:].contiguous(), "x0": 3 * torch.randn(N, n, generator=g)}


DATA = {"arima": arima_data, "lane_change": lane_change_data, "robot": robot_data}


# -- components -------------------------------------------------------------------------------------
class ZeroPlan(ControllerBase):
    """A free controller: the zero plan (u = 0), still on the autograd tape of the reference."""

    def _solve(self, x0: Tensor, reference: Tensor) -> tuple[Tensor, Tensor]:
        p = self.problem
        u = 0.0 * reference[..., :1].expand(-1, -1, p.m)
        return x0.new_zeros(x0.shape[0], p.horizon + 1, p.n), u


class Shift(TensorDictModuleBase):
    """The history plus a fixed perturbation δ ``[N, H, p]`` (the K-step ascent's iterate)."""

    def __init__(self) -> None:
        super().__init__()
        self.in_keys, self.out_keys = [keys.HISTORY], [keys.HISTORY_ADV]
        self.delta: Tensor | None = None

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td.set(keys.HISTORY_ADV, td.get(keys.HISTORY) + self.delta)
        return td


class Experiment:
    """One experiment's data, players and controllers (see the module docstring)."""

    def __init__(self, name: str, N: int) -> None:
        cfg = ROBOT_CONFIG if name == "robot" else load_config(f"{name}.yaml")
        data = DATA[name](N)
        self.name, self.N = name, N
        H, p = data["history"].shape[1:]
        F, q = data["future"].shape[1:]
        hist_std = data["history"].flatten(0, 1).std(0)
        fut_std = data["future"].flatten(0, 1).std(0)
        stats = dict(history_mean=data["history"].flatten(0, 1).mean(0), history_std=hist_std)
        self.forecaster = make("forecaster", "mlp", history_len=H, in_channels=p, horizon=F, out_channels=q,
                               hidden_size=cfg["forecaster"]["hidden_size"], num_layers=cfg["forecaster"]["num_layers"],
                               future_mean=data["future"].flatten(0, 1).mean(0), future_std=fut_std, **stats)
        self.adversary = make("adversary", "mlp", history_len=H, in_channels=p,
                              hidden_size=cfg["adversary"]["hidden_size"], num_layers=cfg["adversary"]["num_layers"],
                              bound=cfg["adversary"].get("bound"), **stats)
        ctrl_kw = {"horizon": F, **{k: v for k, v in cfg["controller"].items() if k != "name"}}  # F: derived by the runner
        self.controllers = {
            "mpc_native": make("controller", cfg["controller"]["name"], **ctrl_kw),
            "lq_tracking": make("controller", "lq_tracking", **{k: v for k, v in ctrl_kw.items() if k not in BOUND_KEYS}),
            "free": ZeroPlan(**{k: v for k, v in ctrl_kw.items() if k not in BOUND_KEYS}),
        }
        self.lam_f, self.lam_a = cfg["game"]["lambda_f"], cfg["game"]["lambda_a"]
        self.scales = dict(history_scale=hist_std.double(), future_scale=fut_std.double())
        self.bound = float(cfg["adversary"].get("bound") or 0.1) * hist_std  # per channel, series units
        td = TensorDict({keys.HISTORY: data["history"], keys.FUTURE: data["future"], keys.X0: data["x0"]}, batch_size=[N])
        with torch.no_grad():  # the truth's plan cost, as the runner precomputes it
            x0, fut = data["x0"], data["future"]
            _, u = self.controllers["mpc_native"].solve(x0, fut)
            td.set(keys.COST_TRUE_PLAN, self.controllers["mpc_native"].control_cost(u, x0, fut))
        self.td = td
        self.pgd = make("adversary", "pgd", history_len=H, in_channels=p, bound=float(cfg["adversary"].get("bound") or 0.1),
                        steps=7, restarts=1, norm="sign", seed=0, **stats)
        self.opt_f = torch.optim.Adam(self.forecaster.parameters(), lr=1e-3)
        self.opt_a = torch.optim.Adam(self.adversary.parameters(), lr=1e-3)
        self.shift = Shift()

    def game(self, controller: str, adversary: TensorDictModuleBase | None) -> GameCost:
        return GameCost(self.forecaster, adversary, self.controllers[controller], self.lam_f, self.lam_a, **self.scales)

    # -- one outer step -----------------------------------------------------------------------------
    def step(self, controller: str, K: int | str) -> None:
        """One outer step (module docstring) with the named controller; ``K = "pgd"``: the
        robust_pgd step through the library's per-sample adversary."""
        loss_key = keys.LOSS_GAME
        if K == "pgd":
            game = self.game(controller, self.pgd)
            self.opt_f.zero_grad()
            game(self.td.clone(recurse=False)).get(loss_key).backward()
            self.opt_f.step()
            return
        if K == 0:
            game = self.game(controller, self.adversary)
            self.opt_f.zero_grad()
            game(self.td.clone(recurse=False)).get(loss_key).backward()
            self.opt_f.step()
            self.opt_a.zero_grad()
            (-game(self.td.clone(recurse=False)).get(loss_key)).backward()
            self.opt_a.step()
            return
        game = self.game(controller, self.shift)
        hist = self.td.get(keys.HISTORY)
        b = self.bound.to(hist)
        alpha = 2.5 * b / K
        delta = torch.zeros_like(hist)
        for _ in range(K):  # projected sign-gradient ascent on each sample's 𝒥
            self.shift.delta = delta.requires_grad_(True)
            total = game(self.td.clone(recurse=False)).get(keys.GAME_COST).sum()
            (g,) = torch.autograd.grad(total, delta)
            delta = torch.maximum(torch.minimum(delta.detach() + alpha * g.sign(), b), -b)
        self.shift.delta = delta
        self.opt_f.zero_grad()
        game(self.td.clone(recurse=False)).get(loss_key).backward()
        self.opt_f.step()

    def networks(self, K: int) -> None:
        """The same passes through the networks alone (no controller, no cost)."""
        hist = self.td.get(keys.HISTORY)
        td = TensorDict({keys.HISTORY: hist}, batch_size=[self.N])
        if K == 0:
            for _ in range(2):
                adv = self.adversary(td.clone(recurse=False)).get(self.adversary.out_keys[0])
                f = self.forecaster(TensorDict({keys.HISTORY: adv}, batch_size=[self.N])).get(keys.FORECAST)
                f.sum().backward()
            return
        delta = torch.zeros_like(hist)
        for _ in range(K):
            delta.requires_grad_(True)
            f = self.forecaster(TensorDict({keys.HISTORY: hist + delta}, batch_size=[self.N])).get(keys.FORECAST)
            (g,) = torch.autograd.grad(f.sum(), delta)
            delta = delta.detach() + 1e-3 * g.sign()
        self.forecaster(TensorDict({keys.HISTORY: hist + delta}, batch_size=[self.N])).get(keys.FORECAST).sum().backward()


def timed(fn: Callable[[], Any], repeats: int, warmup: int = 2) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def controller_calls(exp: Experiment, name: str, repeats: int) -> list[float]:
    """Forward + backward of the controller alone on forecasts that move a little between calls."""
    ctrl = exp.controllers[name]
    x0 = exp.td.get(keys.X0)
    with torch.no_grad():
        base = exp.forecaster(TensorDict({keys.HISTORY: exp.td.get(keys.HISTORY)}, batch_size=[exp.N])).get(keys.FORECAST)
    g = torch.Generator().manual_seed(0)
    w = torch.randn(base.shape, generator=g)
    state = {"i": 0}

    def call() -> None:
        state["i"] += 1
        ref = (base + 1e-3 * torch.randn(base.shape, generator=g)).requires_grad_(True)
        x, u = ctrl.solve(x0, ref)
        ((u * w[..., : u.shape[-1]]).sum() + x.sum()).backward()

    return timed(call, repeats)


def ms(ts: list[float]) -> str:
    return f"{1e3 * statistics.median(ts):.1f} ({1e3 * min(ts):.1f}–{1e3 * max(ts):.1f})"


def run(experiments: list[tuple[str, int]], repeats: int, thread_check: bool) -> str:
    lines = []
    for name, N in experiments:
        exp = Experiment(name, N)
        lines += [f"\n### {name}, N = {N}\n",
                  "| K | step, mpc_native ms | step, lq_tracking ms | step, free controller ms | controller (native) ms "
                  "| controller (closed form) ms | networks ms | rest ms | native / closed form (controller) |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for K in (("pgd",) if name == "robot" else (0, 7, "pgd")):
            t = {c: timed(lambda c=c: exp.step(c, K), repeats) for c in ("mpc_native", "lq_tracking", "free")}
            net = timed(lambda: exp.networks(7 if K == "pgd" else K), repeats)
            med = {c: statistics.median(v) for c, v in t.items()}
            c_nat, c_lq = med["mpc_native"] - med["free"], med["lq_tracking"] - med["free"]
            rest = med["free"] - statistics.median(net)
            lines.append(f"| {'7 (pgd)' if K == 'pgd' else K} | {ms(t['mpc_native'])} | {ms(t['lq_tracking'])} | {ms(t['free'])} | {1e3 * c_nat:.1f} | "
                         f"{1e3 * c_lq:.1f} | {ms(net)} | {1e3 * rest:.1f} | "
                         f"{f'{c_nat / c_lq:.2g}' if c_lq > 0.05 * med['free'] else '— (closed form within noise)'} |")
            print(lines[-1], flush=True)
        stats = exp.controllers["mpc_native"].stats_dict()
        cn, cl = controller_calls(exp, "mpc_native", 3 * repeats), controller_calls(exp, "lq_tracking", 3 * repeats)
        lines += ["", f"Controller alone, forward + backward per call ({3 * repeats} calls, forecasts moving by ~1e-3): "
                  f"mpc_native {ms(cn)} ms, lq_tracking {ms(cl)} ms, ratio of medians "
                  f"{statistics.median(cn) / statistics.median(cl):.2f}. Last native call: bounds active on "
                  f"{stats['active_share']:.0%} of rows, {stats['searched_rows']} rows searched, "
                  f"{stats['pdas_iterations']} active-set iterations, {stats['fallback_rows']} fallback rows."]
        print(lines[-1], flush=True)
        if thread_check and name != "robot":
            n0 = torch.get_num_threads()
            for threads in (1, 2):
                torch.set_num_threads(threads)
                ts = controller_calls(exp, "mpc_native", 3 * repeats)
                lines.append(f"- {threads} thread(s): mpc_native per call {ms(ts)} ms")
                print(lines[-1], flush=True)
            torch.set_num_threads(n0)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="N = 500 / 100, 2 repeats (a smoke test)")
    ap.add_argument("--repeats", type=int, default=None, help="timed steps per cell (default 7)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1; see the thread check)")
    ap.add_argument("--no-thread-check", action="store_true", help="skip the 1 vs 2 threads comparison")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "game.md")
    args = ap.parse_args(argv)
    repeats = args.repeats or (2 if args.quick else 7)
    experiments = ([("arima", 500), ("lane_change", 100), ("robot", 64)] if args.quick
                   else [("arima", 8000), ("lane_change", 1000), ("robot", 256)])
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    started = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        body = run(experiments, repeats, not args.no_thread_check)
    header = (
        f"# One outer game step: controller, networks and the rest\n\n"
        f"Made by `{' '.join(['python benchmarks/game.py', *(argv if argv is not None else sys.argv[1:])])}` on "
        f"{started}: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{args.threads} thread(s), load average {load:.1f} at the start (each unit is about one core busy with "
        f"another job; on 2 cores, 1 means one core left). Cells: median (min–max) over {repeats} steps after two "
        f"warm-ups; derived columns are differences of medians (see the module docstring of benchmarks/game.py). "
        f"Float32 players, the controller computes in float64.\n"
    )
    text = header + body + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
