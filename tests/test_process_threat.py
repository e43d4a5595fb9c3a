"""The process-level threat model (design §7.4): the ARIMA generator in torch, the attack over the
innovations of history and future, the ``process_attack`` condition and the ``robust_process``
scheme."""

import itertools
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from robustgame import keys, make
from robustgame.adversaries.process import ProcessAttack, ProcessBudget, ProcessCost, maximize_innovations
from robustgame.costs import GameCost
from robustgame.datasets.arima import arma11_recursion
from robustgame.datasets.arima_torch import arma11_torch, innovation_response, perturbed_windows, process_tensors
from robustgame.errors import ConfigError
from robustgame.scoring import per_sample_costs, true_plan_costs

# -- the generator --------------------------------------------------------------------------------

#: sums of the windows of make("dataset", "arima", seed=5, n_train=40, n_test=30, n_ood=20,
#: n_extra=10, dtype="float64") as the code before this threat model drew them (main at dd525d5):
#: keeping the innovations must not change a single window
BEFORE = {
    "1.0": {"train": (1336.296627578647, 1428.878017206238), "test": (950.5411966513595, 1031.953126127004),
            "ood": (568.1029077132546, 581.5149846041336), "extra": (301.01880718697356, 370.2986677736583)},
    "stationary": {"train": (1427.9277497156625, 1429.6095444916573), "test": (1036.3443023671978, 1034.7972385884966),
                   "ood": (580.5219362391683, 581.5180617418196), "extra": (373.3096705918917, 374.8405074725433)},
}


def _arima(dtype="float64", **kw):
    args = dict(seed=5, n_train=40, n_test=30, n_ood=20, n_extra=10, real_series=(), dtype=dtype)
    args.update(kw)
    return make("dataset", "arima", **args)


@pytest.mark.parametrize("s0", [1.0, "stationary"])
def test_the_windows_are_those_drawn_before(s0):
    ds = _arima(s0=s0)
    for split, (h, f) in BEFORE[str(s0)].items():
        td = ds.split(split)
        assert float(td[keys.HISTORY].sum()) == h and float(td[keys.FUTURE].sum()) == f, split


@pytest.mark.parametrize("s0", [1.0, "stationary"])
@pytest.mark.parametrize("split", ["train", "test", "ood", "extra"])
def test_the_generator_reproduces_the_stored_windows_exactly(split, s0):
    ds = _arima(s0=s0)
    p = process_tensors(ds.arma_process(split))
    s = arma11_torch(p["mu"], p["alpha"], p["beta"], p["w"], p["s0"])
    td = ds.split(split)
    assert torch.equal(s, torch.cat([td[keys.HISTORY], td[keys.FUTURE]], 1)[..., 0])  # bit for bit in float64
    td32 = _arima("float32", s0=s0).split(split)
    assert torch.equal(s.float(), torch.cat([td32[keys.HISTORY], td32[keys.FUTURE]], 1)[..., 0])
    assert float(p["sigma"]) == (0.05 if split == "ood" else 0.01)
    # and the numpy recursion agrees with the torch one on perturbed innovations too
    w = p["w"] + 0.3 * torch.randn_like(p["w"])
    ref = arma11_recursion(p["mu"].numpy(), p["alpha"].numpy(), p["beta"].numpy(), w.numpy(), p["s0"].numpy())
    np.testing.assert_array_equal(arma11_torch(p["mu"], p["alpha"], p["beta"], w, p["s0"]).numpy(), ref)


def test_the_real_split_has_no_generator():
    ds = make("dataset", "arima", seed=0, n_train=16, n_test=8, n_ood=8, real_series=("nile",), real_stride=20)
    with pytest.raises(ConfigError, match="no generator"):
        ds.arma_process("real")


def test_the_impulse_response_is_the_jacobian_and_moves_history_and_future():
    p = process_tensors(_arima().arma_process("test"))
    p = {k: (v[:5] if v.ndim else v) for k, v in p.items()}
    D = p["w"].shape[1]
    M = innovation_response(p["alpha"], p["beta"], D)
    for i in range(5):
        J = torch.autograd.functional.jacobian(
            lambda w: arma11_torch(p["mu"][i:i + 1], p["alpha"][i:i + 1], p["beta"][i:i + 1], w, p["s0"][i:i + 1]),
            p["w"][i:i + 1])
        torch.testing.assert_close(M[i], J[0, :, 0], rtol=0, atol=1e-12)
    s = arma11_torch(p["mu"], p["alpha"], p["beta"], p["w"], p["s0"])
    dw = torch.randn_like(p["w"])
    h, f = perturbed_windows(s[:, :25, None], s[:, 25:, None], M, dw)
    moved = arma11_torch(p["mu"], p["alpha"], p["beta"], p["w"] + dw, p["s0"])
    torch.testing.assert_close(torch.cat([h, f], 1)[..., 0], moved, rtol=0, atol=1e-12)
    assert (h - s[:, :25, None]).abs().amax() > 0.1 and (f - s[:, 25:, None]).abs().amax() > 0.1


# -- the budget and the ascent ----------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["box", "l2"])
def test_projection_and_random_starts_stay_in_the_budget(kind):
    b = ProcessBudget(kind, 0.7)
    g = torch.Generator().manual_seed(0)
    z = b.random((200, 9), g, torch.zeros(1, dtype=torch.float64))
    assert (b.size(z) <= 0.7 + 1e-12).all()
    far = 5 * torch.randn(50, 9, dtype=torch.float64)
    pz = b.project(far)
    assert (b.size(pz) <= 0.7 + 1e-12).all()
    assert torch.allclose(b.size(pz), torch.full((50,), 0.7, dtype=torch.float64))  # far points land on the boundary
    inside = 0.5 * b.project(far)
    assert torch.equal(b.project(inside), inside)


def test_the_ascent_reaches_the_l2_worst_case_of_a_quadratic():
    """max ‖A_i z‖² over ‖z‖₂ ≤ r√D is r²D σ_max(A_i)²: the top right singular direction."""
    g = torch.Generator().manual_seed(1)
    A = torch.randn(6, 5, 9, generator=g, dtype=torch.float64)
    r = 0.8
    objective = lambda z: torch.einsum("nfd,nd->nf", A.repeat(z.shape[0] // 6, 1, 1), z).pow(2).sum(-1)
    z, v = maximize_innovations(objective, 6, 9, ProcessBudget("l2", r), steps=60, restarts=1, step_size=None,
                                generator=torch.Generator().manual_seed(0))
    best = r ** 2 * 9 * torch.linalg.matrix_norm(A, ord=2).pow(2)
    assert (v <= best * (1 + 1e-9)).all() and (v >= 0.999 * best).all(), (v / best)
    assert torch.allclose(z.norm(dim=-1), torch.full((6,), r * 3.0, dtype=torch.float64))


class _Linear(TensorDictModuleBase):
    """ŝ_F = G s_H + c, the forecaster whose cost is a quadratic of z."""

    def __init__(self, G, c):
        super().__init__()
        self.G, self.c = torch.nn.Parameter(G.clone()), torch.nn.Parameter(c.clone())
        self.in_keys, self.out_keys = [keys.HISTORY], [keys.FORECAST]

    def forward(self, td):
        return td.set(keys.FORECAST, (td.get(keys.HISTORY)[..., 0] @ self.G.T + self.c).unsqueeze(-1))


def _tiny(n=4, H=4, F=4, seed=2):
    ds = make("dataset", "arima", seed=seed, n_train=16, n_test=n, n_ood=n, history_len=H, horizon=F,
              real_series=(), dtype="float64")
    td = ds.split("test")
    p = process_tensors(ds.arma_process("test"))
    ctrl = make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=F).double()
    return td, p, ctrl, innovation_response(p["alpha"], p["beta"], H + F - 1)


def test_the_attack_reaches_the_box_worst_case_enumerated_over_vertices():
    """A linear forecaster and the unconstrained controller make the reported cost a convex
    quadratic of z, so its box maximum is at one of the 2^7 vertices (T = 8)."""
    td, p, ctrl, M = _tiny()
    g = torch.Generator().manual_seed(4)
    f = _Linear(0.3 * torch.randn(4, 4, generator=g, dtype=torch.float64), torch.zeros(4, dtype=torch.float64))
    game = GameCost(f, None, ctrl, 2.0, 2.0, history_scale=[0.5], future_scale=[0.5])
    cost = ProcessCost(game, td, M, 0.01)
    r = 3.0
    vertices = torch.tensor(list(itertools.product([-r, r], repeat=7)), dtype=torch.float64)  # [128, 7]
    best = torch.stack([ProcessCost(game, td[i:i + 1].expand(128).clone(), M[i:i + 1].expand(128, -1, -1), 0.01)
                        .costs(vertices).detach().max() for i in range(4)])
    z, v = ProcessAttack(ProcessBudget("box", r), steps=30, restarts=2, seed=0).maximize(cost)
    assert (v <= best * (1 + 1e-9)).all() and (v >= best * (1 - 1e-6)).all(), (v, best)
    torch.testing.assert_close(v, cost.costs(z).detach())  # the value is the cost at the point returned


def test_the_attack_reaches_the_l2_worst_case_of_the_reported_cost():
    """With the forecast exact at z = 0 (the bias set per sample, one sample at a time), the
    reported cost is zᵀKz, and its ℓ2-ball maximum is r²D λ_max(K)."""
    td, p, ctrl, M = _tiny()
    r, D = 2.0, 7
    for i in range(4):
        one = td[i:i + 1]
        G = 0.2 * torch.eye(4, dtype=torch.float64)
        c = one[keys.FUTURE][0, :, 0] - G @ one[keys.HISTORY][0, :, 0]
        game = GameCost(_Linear(G, c), None, ctrl, 2.0, 2.0, history_scale=[0.5], future_scale=[0.5])
        cost = ProcessCost(game, one, M[i:i + 1], 0.01)
        exact = ProcessCost(game, one, M[i:i + 1], 0.01)
        exact.envelope = False  # the Hessian needs the truth's plan differentiated (the envelope is first order)
        K = torch.autograd.functional.hessian(lambda z: exact.costs(z.reshape(1, D))[0],
                                              torch.zeros(D, dtype=torch.float64)) / 2
        assert abs(float(cost.costs(torch.zeros(1, D, dtype=torch.float64)).detach())) < 1e-9
        best = r ** 2 * D * torch.linalg.eigvalsh(K).max()
        _, v = ProcessAttack(ProcessBudget("l2", r), steps=80, restarts=1, seed=0).maximize(cost)
        assert float(v) <= float(best) * (1 + 1e-9) and float(v) >= 0.999 * float(best), (float(v), float(best))


def test_the_truth_plan_cost_is_differentiated_exactly_through_the_envelope():
    """The gradient the attack uses (the truth's plan held at its solution) is the gradient of the
    cost with the truth's plan differentiated through the bounded MPC."""
    td, p, _, M = _tiny(n=6)
    ctrl = make("controller", "mpc_native", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=4,
                u_min=[-1.0], u_max=[1.0], x_min=[-2.0], x_max=[12.0]).double()
    f = _Linear(0.25 * torch.ones(4, 4, dtype=torch.float64), torch.zeros(4, dtype=torch.float64))
    game = GameCost(f, None, ctrl, 2.0, 2.0, history_scale=[0.5], future_scale=[0.5])
    env = ProcessCost(game, td, M, 0.01)
    full = ProcessCost(game, td, M, 0.01)
    full.envelope = False
    assert env.envelope
    z = 2 * torch.randn(6, 7, dtype=torch.float64)
    ga = torch.autograd.grad(env.costs(z.requires_grad_()).sum(), z)[0]
    gb = torch.autograd.grad(full.costs(z).sum(), z)[0]
    torch.testing.assert_close(ga, gb, rtol=1e-7, atol=1e-9)


# -- the scheme's objective ---------------------------------------------------------------------------

def _trainer_case():
    from robustgame.schemes.process import ALPHA, BETA, ProcessInnerMaxConfig, ProcessTrainer

    td, p, _, M = _tiny(n=6)
    ctrl = make("controller", "mpc_native", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=4,
                u_min=[-1.0], u_max=[1.0], x_min=[-2.0], x_max=[12.0]).double()
    torch.manual_seed(0)
    f = make("forecaster", "mlp", history_len=4, in_channels=1, horizon=4, out_channels=1, hidden_size=5).double()
    game = GameCost(f, None, ctrl, 2.0, 2.0, history_scale=[0.5], future_scale=[0.5])
    data = td.clone()
    data.set(keys.ADV_MASK, torch.tensor([False, False, True, True, True, False]))
    data.set(ALPHA, p["alpha"])
    data.set(BETA, p["beta"])
    data.set(keys.COST_TRUE_PLAN, true_plan_costs(ctrl, data))
    cfg = ProcessInnerMaxConfig(budget="l2", radius=2.0, steps=6, restarts=1, iterations=2)
    attack = ProcessAttack(ProcessBudget("l2", 2.0), 6, 1, seed=0)
    return ProcessTrainer(game, data, cfg, 0, attack, 0.01), data, p, f, game


def test_the_scheme_gradient_is_that_of_the_regenerated_windows():
    """Danskin's gradient at z*: the same as the gradient of 𝒥 on windows regenerated from scratch
    (numpy recursion on w + σ z*, truth's plan re-solved), and as central differences."""
    trainer, data, p, f, game = _trainer_case()
    _, _, cost = trainer._attacked(data)
    z, _ = trainer.attack.maximize(cost)
    assert float(trainer.attack.budget.size(z).max()) > 1.0  # the attack moved
    loss, _ = trainer.loss_at(data, z)
    params = list(f.parameters())
    grads = torch.autograd.grad(loss, params)
    # the reference: regenerate the attacked rows' windows with the numpy recursion
    rows = data[keys.ADV_MASK].nonzero().flatten()
    w = p["w"].clone()
    w[rows] += 0.01 * z
    s = torch.as_tensor(arma11_recursion(p["mu"].numpy(), p["alpha"].numpy(), p["beta"].numpy(), w.numpy(),
                                         p["s0"].numpy()))
    ref = data.select(keys.HISTORY, keys.FUTURE, keys.X0).clone()
    ref.set(keys.HISTORY, s[:, :4, None])
    ref.set(keys.FUTURE, s[:, 4:, None])
    ref_loss = game(ref).get(keys.LOSS_GAME)  # the clean rows are unchanged (their w did not move)
    torch.testing.assert_close(loss, ref_loss, rtol=1e-10, atol=1e-10)
    for a, b in zip(grads, torch.autograd.grad(ref_loss, params)):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-10)
    # central differences along a random direction, z* held fixed
    v = [torch.randn_like(q) for q in params]
    eps = 1e-6
    with torch.no_grad():
        for q, d in zip(params, v):
            q.add_(eps * d)
        up = trainer.loss_at(data, z)[0]
        for q, d in zip(params, v):
            q.sub_(2 * eps * d)
        down = trainer.loss_at(data, z)[0]
        for q, d in zip(params, v):
            q.add_(eps * d)
    fd = float(up - down) / (2 * eps)
    an = sum(float((g * d).sum()) for g, d in zip(grads, v))
    assert math.isclose(fd, an, rel_tol=1e-5, abs_tol=1e-7), (fd, an)


def test_the_scheme_step_descends_on_the_attacked_rows_at_their_maximiser():
    trainer, data, *_ = _trainer_case()
    state = trainer.attack.generator.get_state()
    loss, logged = trainer.objective(data)
    trainer.attack.generator.set_state(state)
    _, _, cost = trainer._attacked(data)
    z, v = trainer.attack.maximize(cost)
    torch.testing.assert_close(loss, trainer.loss_at(data, z)[0])
    assert logged["attacked_cost"] == pytest.approx(float(v.mean()))
    clean = trainer.game_cost(data).get(keys.GAME_COST)
    assert float(v.mean()) > float(clean.detach()[data[keys.ADV_MASK]].mean())  # the attack raised those rows' cost


# -- the condition ---------------------------------------------------------------------------------------

def test_the_cost_at_zero_is_the_clean_reported_cost():
    td, p, _, M = _tiny(n=6)
    ctrl = make("controller", "mpc_native", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=4,
                u_min=[-1.0], u_max=[1.0], x_min=[-2.0], x_max=[12.0]).double()
    f = _Linear(0.25 * torch.ones(4, 4, dtype=torch.float64), torch.zeros(4, dtype=torch.float64))
    game = GameCost(f, None, ctrl, 2.0, 2.0, history_scale=[0.5], future_scale=[0.5])
    clean = per_sample_costs(f, ctrl, td, 2.0, 2.0, history_scale=torch.tensor([0.5]),
                             future_scale=torch.tensor([0.5]))["cost"]
    torch.testing.assert_close(ProcessCost(game, td, M, 0.01).costs(torch.zeros(6, 7, dtype=torch.float64)).detach(),
                               clean)


def test_a_dataset_without_a_generator_is_refused():
    from types import SimpleNamespace

    from robustgame.conditions.process_attack import check_process_dataset

    check_process_dataset(SimpleNamespace(dataset=SimpleNamespace(name="arima")), "x")
    with pytest.raises(ConfigError, match="does not keep its generator"):
        check_process_dataset(SimpleNamespace(dataset=SimpleNamespace(name="lane_change")), "x")


def test_the_condition_keeps_the_contract():
    from robustgame.testing import check_condition

    check_condition("process_attack", steps=3, restarts=1)


def test_the_scheme_keeps_the_contract():
    from robustgame.testing import check_scheme

    check_scheme("robust_process", iterations=3, steps=2)


def test_the_condition_scores_the_regenerated_windows():
    """In a tiny real run, process_attack's windows are the test windows regenerated with
    innovations moved inside the budget, and raise every scheme's mean cost above original's."""
    import tempfile
    from pathlib import Path

    from robustgame.analysis import load_run
    from robustgame.testing.runs import _config, _run

    cfg = _config(["original", "robust_process"], ["original", "process_attack"], ("process_attack.radius=2.0",))
    with tempfile.TemporaryDirectory() as tmp:
        res = _run(cfg, Path(tmp) / "a")
        rep = res["condition_reports"]["process_attack"]
        assert rep["budget"] == "l2" and all(0.0 < s <= 2.0 + 1e-9 for s in rep["mean_size"].values())
        for s in ("original", "robust_process"):
            assert np.mean(res["schemes"][s]["process_attack"]["per_sample"]) > \
                np.mean(res["schemes"][s]["original"]["per_sample"])


def test_the_constant_points_are_candidates():
    """Every sample costs at least what both constant points ±r (a shift of every innovation) do,
    even with a single ascent step, on a ReLU forecaster and the bounded MPC."""
    td, p, _, M = _tiny(n=8)
    ctrl = make("controller", "mpc_native", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=4,
                u_min=[-1.0], u_max=[1.0], x_min=[-2.0], x_max=[12.0]).double()
    torch.manual_seed(1)
    f = make("forecaster", "mlp", history_len=4, in_channels=1, horizon=4, out_channels=1, hidden_size=5).double()
    cost = ProcessCost(GameCost(f, None, ctrl, 2.0, 2.0, history_scale=[0.5], future_scale=[0.5]), td, M, 0.01)
    for kind in ("box", "l2"):
        _, v = ProcessAttack(ProcessBudget(kind, 3.0), steps=1, restarts=1, seed=0).maximize(cost)
        ones = torch.full((8, 7), 3.0, dtype=torch.float64)
        with torch.no_grad():
            floor = torch.maximum(cost.costs(ones), cost.costs(-ones))
        assert (v >= floor).all(), kind
