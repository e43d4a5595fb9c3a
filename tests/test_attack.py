"""The ``attack`` condition (design §7.1): it maximises what it reports, and every member of its
ensemble (sign and ℓ2 PGD, a restart, the gradient-free random search, transfer between schemes)
finds a worst case the others miss on a problem built for it.

The problems are tiny and their worst cases are known independently: enumerated over the
box's vertices, or written down by hand.
"""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from robustgame import GameCost, keys, make
from robustgame.conditions.attacked import ATTACK_MEMBERS, Attack, AttackConfig
from robustgame.errors import ConfigError, InvalidInputError
from robustgame.options import build_configured
from robustgame.scoring import prepare_condition

B = 0.5  # the box's half-width (history_std = 1, so normalised units are the history's units)


class Fn(TensorDictModuleBase):
    """A forecaster ``history [N, H, 1] -> forecast [N, F, 1]`` given by a function."""

    def __init__(self, fn):
        super().__init__()
        self.fn = fn
        self.in_keys, self.out_keys = [keys.HISTORY], [keys.FORECAST]

    def forward(self, td):
        td.set(keys.FORECAST, self.fn(td.get(keys.HISTORY)))
        return td


class NoControl:
    """A controller whose plans cost nothing: the reported cost is then λf‖s_F − ŝ_F‖² alone,
    so a forecaster makes it any function of δ a test needs."""

    in_keys, out_keys = [keys.X0, "reference"], [("plan", "x"), ("plan", "u")]

    def solve(self, x0, reference):
        return x0.new_zeros(x0.shape[0], reference.shape[1] + 1, 1), reference.new_zeros(reference.shape)

    def control_cost(self, u, x0, future):
        return u.new_zeros(u.shape[0])


class Exp:
    """The part of a run the attack condition asks for (:class:`robustgame.context.ExperimentView`)."""

    def __init__(self, controller, H, lambda_f=1.0, lambda_a=0.0, random_start=False, penalty=False):
        self.controller, self.H, self.lf, self.la, self.random_start = controller, H, lambda_f, lambda_a, random_start
        self.cfg = SimpleNamespace(seed=0, evaluation=SimpleNamespace(batch_size=4096,
                                                                      include_perturbation_penalty=penalty))

    def game_cost(self, forecaster, adversary=None):
        return GameCost(forecaster, adversary, self.controller, self.lf, self.la)

    def inner_max(self, *, steps, restarts=1, norm="sign", step_size=None, seed=0, bound=None):
        return make("adversary", "pgd", history_len=self.H, in_channels=1, bound=B if bound is None else bound,
                    steps=steps, restarts=restarts, norm=norm, step_size=step_size, seed=seed,
                    random_start=self.random_start).double()

    def per_sample_adversary(self, name, *, bound=None, history_len=None, **args):
        return make("adversary", name, history_len=history_len or self.H, in_channels=1,
                    bound=B if bound is None else bound, **args).double()

    def cost_kwargs(self):
        return dict(lambda_f=self.lf, lambda_a=self.la, history_scale=None, future_scale=None,
                    include_perturbation_penalty=self.cfg.evaluation.include_perturbation_penalty, batch_size=4096)


def attack(exp, **options):
    cond = build_configured(Attack, "attack", AttackConfig(**options))
    return cond, SimpleNamespace(exp=exp, cfg=exp.cfg)


def run(cond, ctx, forecasters: dict, td):
    """The evaluation phase's calls for one condition: prepare_schemes, then inputs and score per scheme."""
    cond.prepare_schemes(ctx, dict(forecasters), td)
    out = {}
    for s, f in forecasters.items():
        inputs = cond.inputs(ctx, s, f, td)
        out[s] = (inputs.get(keys.HISTORY_ADV), cond.score(ctx, f, inputs).numpy())
    return out


def batch(n, H, F, seed=0, x0=None):
    g = torch.Generator().manual_seed(seed)
    h = torch.randn(n, H, 1, generator=g, dtype=torch.float64)
    fut = torch.randn(n, F, 1, generator=g, dtype=torch.float64)
    x0 = torch.randn(n, 1, generator=g, dtype=torch.float64) if x0 is None else x0
    return TensorDict({keys.HISTORY: h, keys.FUTURE: fut, keys.X0: x0}, batch_size=[n])


def vertices(H):
    return [torch.tensor(v, dtype=torch.float64).reshape(1, H, 1) * B for v in itertools.product((-1, 1), repeat=H)]


# -- (a) the penalty-free attack reaches the closed-form worst case ---------------------------------------
H, F = 4, 3


def _lq_problem():
    ctrl = make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=F).double()
    g = torch.Generator().manual_seed(5)
    W = torch.randn(H, F, generator=g, dtype=torch.float64)
    forecaster = Fn(lambda h: (h[..., 0] @ W).unsqueeze(-1) + 0.3)
    return ctrl, W, forecaster


def _reported_by_hand(W, td, delta):
    """J^C(û) − J^C(u) + λf‖s_F − ŝ_F‖² for x_{t+1} = x_t − u_t, Q = R = 1 (λf = 1), from the
    closed-form unconstrained plan of each reference, in NumPy."""
    F_ = W.shape[1]
    # x_t = x0 − Σ_{j<t} u_j, so the tracked outputs are L(x0·1 − S u) with S lower-triangular ones
    S = np.tril(np.ones((F_, F_)))
    Hm = S.T @ S + np.eye(F_)

    def plan(x0, ref):  # argmin ‖x0·1 − S u − ref‖² + ‖u‖²
        return np.linalg.solve(Hm, S.T @ (x0 * np.ones(F_) - ref))

    def jc(u, x0, fut):
        return float(np.sum((x0 - S @ u - fut) ** 2) + np.sum(u ** 2))

    h, fut, x0 = (td.get(k).numpy() for k in (keys.HISTORY, keys.FUTURE, keys.X0))
    out = []
    for i in range(h.shape[0]):
        fc = (h[i, :, 0] + delta[i]) @ W.numpy() + 0.3
        f_, x = fut[i, :, 0], float(x0[i, 0])
        out.append(jc(plan(x, fc), x, f_) - jc(plan(x, f_), x, f_) + np.sum((f_ - fc) ** 2))
    return np.array(out)


def test_the_reported_objective_reaches_the_vertex_maximiser_of_a_convex_quadratic():
    """Linear forecaster + unconstrained LQ plan: the reported cost is a convex quadratic in δ, so
    its maximum over the box is at one of its 2^H vertices, enumerated here in NumPy. (A convex
    function can have local maxima at other vertices, where PGD alone may stop: the default
    ensemble, the random search included, reaches the global one.)"""
    ctrl, W, f = _lq_problem()
    td = prepare_condition(batch(6, H, F), ctrl)
    exp = Exp(ctrl, H, lambda_f=1.0, lambda_a=5.0, random_start=True)
    cond, ctx = attack(exp)  # the defaults: every member (transfer has nothing to transfer with one scheme)
    hist, cost = run(cond, ctx, {"a": f}, td)["a"]
    delta = (hist - td.get(keys.HISTORY))[..., 0].numpy()
    assert np.abs(delta).max() <= B * (1 + 1e-12)
    by_vertex = np.stack([_reported_by_hand(W, td, np.repeat(v[..., 0].numpy(), 6, 0)) for v in vertices(H)])
    best = by_vertex.max(axis=0)
    np.testing.assert_allclose(cost, best, rtol=1e-9, atol=1e-9)  # the box maximiser, on every sample
    np.testing.assert_allclose(cost, _reported_by_hand(W, td, delta), rtol=1e-9, atol=1e-9)  # what it reports
    assert cond.report()["objective"] == "reported"


def test_the_penalised_objective_misses_that_maximiser_and_reports_its_own_payoff():
    """With λa = 5 the penalised payoff's maximiser lies inside the box, so its penalty-free cost is
    below the vertex maximum: the old objective flattered the forecaster. It then reports 𝒥_i,
    the penalty included, and says so."""
    ctrl, W, f = _lq_problem()
    td = prepare_condition(batch(6, H, F), ctrl)
    exp = Exp(ctrl, H, lambda_f=1.0, lambda_a=5.0, random_start=True)
    cond, ctx = attack(exp, members=["sign"], steps=50, restarts=2, objective="penalised")
    hist, cost = run(cond, ctx, {"a": f}, td)["a"]
    delta = (hist - td.get(keys.HISTORY))[..., 0].numpy()
    free = _reported_by_hand(W, td, delta)
    np.testing.assert_allclose(cost, free - 5.0 * (delta ** 2).sum(axis=1), rtol=1e-9, atol=1e-9)
    best = np.stack([_reported_by_hand(W, td, np.repeat(v[..., 0].numpy(), 6, 0)) for v in vertices(H)]).max(0)
    assert (free < best - 1e-6).any() and (free <= best + 1e-9).all()
    rep = cond.report()
    assert rep["objective"] == "penalised" and "penalised" in rep["note"]


# -- (b), (c): every member finds a worst case the others miss ---------------------------------------------
#: the hidden sign pattern of the staircase below (its maximiser is the vertex PATTERN·b)
PATTERN = torch.tensor([1.0, -1.0, -1.0, 1.0, -1.0, 1.0], dtype=torch.float64).reshape(1, 6, 1)


def _staircase(h):
    """3 + the number of time steps at the pattern's vertex: a forecast with zero gradient
    everywhere (obfuscated gradients) whose value still says which way is up. Clean history 0."""
    at = (h * PATTERN[:, : h.shape[1]] >= B * (1 - 1e-9)).to(h.dtype)
    return (3.0 + at.sum(dim=1, keepdim=True)).expand(-1, 1, -1)


def _zero_truth(n, Hh, seed=0):
    """n samples with history 0, s_F = 0 (so δ is the perturbed history and the cost ‖ŝ_F‖²)."""
    td = batch(n, Hh, 1, seed)
    td.set(keys.HISTORY, torch.zeros(n, Hh, 1, dtype=torch.float64))
    td.set(keys.FUTURE, torch.zeros(n, 1, 1, dtype=torch.float64))
    return prepare_condition(td, NoControl())


def _cost_by_hand(fn, td, delta):
    """The reported cost with NoControl and s_F = 0: ‖ŝ_F‖² (λf = 1)."""
    with torch.no_grad():
        return fn(td.get(keys.HISTORY) + delta).pow(2).flatten(1).sum(1).numpy()


def test_random_search_beats_pgd_where_the_gradient_is_zero():
    Hh, n = 6, 8
    td = _zero_truth(n, Hh)
    f = Fn(_staircase)
    x = td.get(keys.HISTORY)
    clean = _cost_by_hand(f.fn, td, torch.zeros_like(x))
    best = np.stack([_cost_by_hand(f.fn, td, v) for v in vertices(Hh)]).max(0)
    np.testing.assert_allclose(best, (3.0 + Hh) ** 2)
    np.testing.assert_allclose(clean, 9.0)

    exp = Exp(NoControl(), Hh, random_start=True)
    pgd, ctx = attack(exp, members=["sign", "l2"], steps=20, restarts=2)
    hist, pgd_cost = run(pgd, ctx, {"a": f}, td)["a"]
    # ∂cost/∂δ = 0 at δ = 0 and at PGD's (random) start, which is no vertex: PGD found nothing
    d = (hist - x).clone().requires_grad_(True)
    assert not f.fn(x + d).requires_grad
    np.testing.assert_allclose(pgd_cost, clean, rtol=1e-12)
    rs, ctx = attack(exp, members=["sign", "l2", "random_search"], steps=20, restarts=2, queries=60)
    hist, cost = run(rs, ctx, {"a": f}, td)["a"]
    np.testing.assert_allclose(cost, best, rtol=1e-12)  # the vertex maximiser, found without a gradient
    np.testing.assert_allclose(cost, _cost_by_hand(f.fn, td, hist - x), rtol=1e-12)
    assert rs.report()["wins"]["a"]["random_search"] == n


def _only_member_case(member):
    """(forecasters, td, exp, members, options) on which ``member`` alone finds the worst case."""
    if member == "sign":  # linear: one sign step reaches the vertex, one ℓ2 step leaves z2 near 0
        Hh, fns = 2, {"a": lambda h: (h[:, :1] + 0.01 * h[:, 1:2] + 10.0)}
        return fns, _zero_truth(5, Hh), Exp(NoControl(), Hh), ["sign", "l2"], dict(steps=1, restarts=1, step_size=1.0)
    if member == "l2":  # an interior maximiser at z = (b, 0.2 b): ℓ2 steps towards it, sign goes to a vertex
        Hh = 2
        fns = {"a": lambda h: 10.0 - (h[:, :1] - B) ** 2 - (h[:, 1:2] - 0.2 * B) ** 2}
        return (fns, _zero_truth(5, Hh), Exp(NoControl(), Hh), ["sign", "l2", "random_search"],
                dict(steps=1, restarts=1, step_size=B, queries=20))
    if member == "random_search":
        Hh = 6
        return ({"a": _staircase}, _zero_truth(5, Hh), Exp(NoControl(), Hh, random_start=True),
                ["sign", "l2", "random_search"], dict(steps=5, restarts=1, queries=60))
    if member == "transfer":  # b's smooth cost shows the +b vertex; a's is flat where a's own members look
        Hh = 6
        fns = {"a": _staircase, "b": lambda h: h.mean(dim=1, keepdim=True) + 3.0}
        return fns, _zero_truth(5, Hh), Exp(NoControl(), Hh), ["sign", "random_search", "transfer"], dict(
            steps=5, restarts=1, queries=1)
    raise AssertionError(member)


@pytest.mark.parametrize("member", ATTACK_MEMBERS)
def test_dropping_any_member_loses_a_worst_case(member):
    """Per member, a case where only it finds the worst case: the ensemble's cost equals that
    member's, on every sample, and is strictly above the ensemble without it."""
    fns, td, exp, members, opts = _only_member_case(member)
    forecasters = {s: Fn(fn) for s, fn in fns.items()}
    full, ctx = attack(exp, members=members, **opts)
    with_it = run(full, ctx, forecasters, td)["a"][1]
    rest = [m for m in members if m != member]
    without, ctx = attack(exp, members=rest, **opts)
    without_it = run(without, ctx, forecasters, td)["a"][1]
    assert (with_it > without_it + 1e-9).all(), (member, with_it, without_it)
    rep = full.report()
    assert rep["wins"]["a"][member] == 5 and sum(rep["wins"]["a"].values()) == 5
    assert rep["member_mean"]["a"][member] == pytest.approx(float(with_it.mean()), rel=1e-12)
    x = td.get(keys.HISTORY)
    if member == "transfer":  # a's worst case is b's maximiser, the +b vertex, re-scored on a
        np.testing.assert_allclose(with_it, _cost_by_hand(fns["a"], td, torch.full_like(x, B)), rtol=1e-12)
        np.testing.assert_allclose(with_it, (3.0 + 3.0) ** 2)  # three of the pattern's six signs are +
    if member == "sign":
        np.testing.assert_allclose(with_it, _cost_by_hand(fns["a"], td, torch.full_like(x, B)), rtol=1e-12)
    if member == "l2":  # one ℓ2 step of length b·(1.387, 0.277) from 0, the first coordinate clipped at b
        g = np.array([2 * B, 0.4 * B])
        step = B * g / np.sqrt((g ** 2).mean())
        z = torch.tensor(np.minimum(step, B)).reshape(1, 2, 1).expand_as(x)
        np.testing.assert_allclose(with_it, _cost_by_hand(fns["a"], td, z), rtol=1e-9)
    if member == "random_search":
        np.testing.assert_allclose(with_it, (3.0 + 6) ** 2)


def test_dropping_a_restart_loses_a_worst_case():
    """Two vertex maxima, the global one at +b: a start left of −b/4 climbs to the local one at −b.
    The second random start rescues some samples; where it does they reach the global maximum."""
    fn = lambda h: 10.0 + h ** 2 + 0.5 * B * h  # noqa: E731
    td = _zero_truth(32, 1, seed=3)
    exp = Exp(NoControl(), 1, random_start=True)
    one, ctx = attack(exp, members=["sign"], steps=10, restarts=1)
    c1 = run(one, ctx, {"a": Fn(fn)}, td)["a"][1]
    two, ctx = attack(exp, members=["sign"], steps=10, restarts=2)
    c2 = run(two, ctx, {"a": Fn(fn)}, td)["a"][1]
    top, local = (10.0 + B ** 2 + 0.5 * B ** 2) ** 2, (10.0 + B ** 2 - 0.5 * B ** 2) ** 2
    assert (c2 >= c1 - 1e-12).all() and (c2 > c1 + 1e-9).any()
    np.testing.assert_allclose(c2[c2 > c1 + 1e-9], top, rtol=1e-12)
    assert np.isclose(c1, local, rtol=1e-9).any()  # restarts = 1 does get stuck


def test_the_worst_case_is_chosen_by_the_reported_cost():
    """Two members, one of which found a larger penalised payoff but a smaller reported cost: the
    reported objective keeps the other (attack_histories compares the reported cost)."""
    Hh = 1
    td = _zero_truth(4, Hh)
    f = Fn(lambda h: h + 3.0)  # reported (3 + δ)²: the +b vertex; with λa = 100, δ = 0 is best
    exp = Exp(NoControl(), Hh, lambda_a=100.0)
    cond, ctx = attack(exp, members=["sign", "random_search"], steps=3, restarts=1, queries=3)
    _, cost = run(cond, ctx, {"a": f}, td)["a"]
    np.testing.assert_allclose(cost, (3.0 + B) ** 2, rtol=1e-12)
    cond, ctx = attack(exp, members=["sign", "random_search"], steps=3, restarts=1, queries=3, objective="penalised")
    _, cost = run(cond, ctx, {"a": f}, td)["a"]
    np.testing.assert_allclose(cost, 9.0, rtol=1e-12)  # δ = 0: the penalised payoff's maximiser


def test_bad_options_are_named_errors():
    cfg = lambda **o: SimpleNamespace(section=lambda name: AttackConfig(**o))  # noqa: E731
    for opts, match in [({"members": ["sign", "pgd"]}, "unknown member 'pgd'"), ({"members": []}, "empty"),
                        ({"objective": "payoff"}, "unknown objective"), ({"queries": 0}, "queries"),
                        ({"members": ["transfer"]}, "only 'transfer'"), ({"members": ["sign", "sign"]}, "twice")]:
        with pytest.raises(ConfigError, match=match):
            Attack.check_config(cfg(**opts), "attack")
    with pytest.raises(InvalidInputError, match="queries"):
        make("adversary", "random_search", history_len=3, in_channels=1, bound=0.3, queries=0)


def test_random_search_is_seeded_and_stays_in_the_box():
    rs = lambda seed: make("adversary", "random_search", history_len=6, in_channels=2, bound=[0.2, 0.4],  # noqa: E731
                           channel_mask=[0, 1], queries=30, seed=seed).double()
    x = torch.randn(7, 6, 2, dtype=torch.float64)
    td = TensorDict({keys.HISTORY: x}, batch_size=[7])
    w = torch.randn(6, 2, dtype=torch.float64)
    cost = lambda h: ((h - x) * w).sum((1, 2)) ** 3  # noqa: E731
    a, b, c = rs(1).maximize(cost, td), rs(1).maximize(cost, td), rs(2).maximize(cost, td)
    assert torch.equal(a, b) and not torch.equal(a, c)
    d = a - x
    assert (d[..., 0].abs() <= 0.2 * (1 + 1e-6)).all() and (d[..., 1].abs() <= 0.4 * (1 + 1e-6)).all()
    moved = d.abs().flatten(1).amax(1) > 0  # a vertex of the box (or δ = 0, where nothing beat it)
    torch.testing.assert_close(d[moved].abs(), torch.tensor([0.2, 0.4], dtype=torch.float32).double().expand_as(d[moved]))
    assert (cost(a) >= cost(x)).all()  # δ = 0 is a candidate


# -- (d) the closed-loop attack ---------------------------------------------------------------------------
def _episodes_by_hand(W, series, x0, K, delta=0.0, windows=None):
    """Episode costs of the linear forecaster + unconstrained scalar MPC (x' = x − u, Q = Q_F = R = 1)
    in NumPy, receding horizon: step k forecasts from ``windows[i, k]`` if given, else from the true
    window shifted by the constant ``delta``."""
    Hh, F_ = W.shape
    S = np.tril(np.ones((F_, F_)))
    Hm = S.T @ S + np.eye(F_)
    out = []
    for i, (s, x) in enumerate(zip(series, x0)):
        cost = 0.0
        for k in range(K):
            w = s[k:k + Hh] + delta if windows is None else windows[i, k]
            fc = w @ W + 0.3
            u = np.linalg.solve(Hm, S.T @ (x * np.ones(F_) - fc))[0]
            x = x - u
            cost += (x - s[Hh + k]) ** 2 + u ** 2
        out.append(cost)
    return np.array(out)


def _closed_loop_case(seed=11, K=4, n=5):
    ctrl, W, f = _lq_problem()
    g = torch.Generator().manual_seed(seed)
    series = torch.randn(n, H + F + K, 1, generator=g, dtype=torch.float64).cumsum(1) * 0.3
    x0 = torch.randn(n, 1, generator=g, dtype=torch.float64)
    exp = Exp(ctrl, H, lambda_f=1.0, lambda_a=5.0, random_start=True)
    exp.cfg.evaluation.closed_loop_steps = K
    shared = TensorDict({"series": series, "x0": x0, "floor": torch.zeros(n, dtype=torch.float64)}, batch_size=[n])
    return ctrl, W.numpy(), f, exp, shared, series[..., 0].numpy(), x0[:, 0].numpy()


def test_the_closed_loop_attack_raises_the_episode_cost_more_than_the_best_constant_vertex():
    """A small known episode: the online attack (every window perturbed, the K perturbations
    chosen together for the episode's cost) costs every episode at least as much as the worse of
    the two constant box vertices ±b added to every observed window, computed by hand, and more
    on some; its reported cost is the hand computation's with the windows it chose."""
    from robustgame.conditions.closed_loop import ClosedLoopAttack, ClosedLoopAttackConfig

    K = 4
    ctrl, W, f, exp, shared, s_np, x_np = _closed_loop_case(K=K)
    cond = build_configured(ClosedLoopAttack, "closed_loop_attack", ClosedLoopAttackConfig(steps=20, restarts=2))
    ctx = SimpleNamespace(exp=exp, cfg=exp.cfg)
    clean = _episodes_by_hand(W, s_np, x_np, K)
    attacked = cond.score(ctx, f, cond.inputs(ctx, "a", f, shared)).numpy()
    vertex = np.maximum(_episodes_by_hand(W, s_np, x_np, K, B), _episodes_by_hand(W, s_np, x_np, K, -B))
    assert (vertex > clean).all()
    assert (attacked >= vertex - 1e-9).all() and (attacked > vertex + 1e-6).any(), (attacked, vertex)
    windows = cond.windows(ctx, f, shared.exclude("floor"), "a")  # deterministic: the same seed
    true = np.stack([[s[k:k + H] for k in range(K)] for s in s_np])
    assert np.abs(windows[..., 0].numpy() - true).max() <= B * (1 + 1e-6)  # inside the box, window by window
    np.testing.assert_allclose(attacked, _episodes_by_hand(W, s_np, x_np, K, windows=windows[..., 0].numpy()),
                               rtol=1e-9)
    # the library's clean episode is the hand computation's (the comparison's footing)
    from robustgame.envs import closed_loop_costs

    np.testing.assert_allclose(closed_loop_costs(f, ctrl, shared.exclude("floor"), K).numpy(), clean, rtol=1e-9)


def test_the_greedy_closed_loop_attack_raises_every_episode_cost():
    """objective: step (PGD on each step's plan cost): every episode costs more than clean."""
    from robustgame.conditions.closed_loop import ClosedLoopAttack, ClosedLoopAttackConfig

    K = 4
    ctrl, W, f, exp, shared, s_np, x_np = _closed_loop_case(K=K)
    cond = build_configured(ClosedLoopAttack, "closed_loop_attack",
                            ClosedLoopAttackConfig(objective="step", steps=20, restarts=2))
    ctx = SimpleNamespace(exp=exp, cfg=exp.cfg)
    attacked = cond.score(ctx, f, cond.inputs(ctx, "a", f, shared)).numpy()
    assert (attacked > _episodes_by_hand(W, s_np, x_np, K) + 1e-6).all()


def test_a_run_says_what_the_attack_maximised_and_which_member_won(tmp_path):
    """results.json's condition_reports and table.md: the objective, and per scheme the samples
    each member won (summing to the test set's size); the reported cost is the penalty-free one
    at the stored histories."""
    import json

    from robustgame.analysis import load_run
    from robustgame.testing.runs import _config, _run

    cfg = _config(["original", "robust_pgd"], ["original", "attack"], ("attack.queries=8",))
    res = _run(cfg, tmp_path / "run")
    rep = res["condition_reports"]["attack"]
    assert rep["objective"] == "reported" and rep["members"] == list(ATTACK_MEMBERS)
    n = len(res["schemes"]["original"]["attack"]["per_sample"])
    for s in ("original", "robust_pgd"):
        assert set(rep["wins"][s]) == set(ATTACK_MEMBERS) and sum(rep["wins"][s].values()) == n
        # the worst case over the members is at least each member's (their means, from the same costs)
        assert res["schemes"][s]["attack"]["mean"] >= max(rep["member_mean"][s].values()) - 1e-6
    table = (tmp_path / "run" / "table.md").read_text()
    assert "maximised the reported per-sample cost" in table and "| random_search |" in table
    assert json.loads((tmp_path / "run" / "results.json").read_text())["condition_reports"] == json.loads(
        json.dumps(res["condition_reports"]))
    run = load_run(tmp_path / "run")
    h = run.histories("attack", "robust_pgd")
    assert h is not None
