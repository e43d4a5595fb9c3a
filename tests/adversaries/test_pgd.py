"""The per-sample PGD adversary against closed forms and an independent QP solve (cvxpy)."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from robustgame import GameCost, keys, make
from robustgame.errors import InvalidInputError, ShapeError

H, P = 5, 3


def _pgd(**kw):
    kw.setdefault("bound", 0.5)
    return make("adversary", "pgd", history_len=H, in_channels=P, **kw)


def _td(n: int = 6, seed: int = 0, dtype=torch.float32) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(history=torch.randn(n, H, P, generator=g, dtype=dtype), batch_size=[n])


def test_linear_cost_reaches_the_vertex_of_the_box() -> None:
    """max_{|z| ≤ b} ⟨c_i, z⟩ is z = b·sign(c_i); physical δ = z·σ on the masked channels."""
    std = torch.tensor([2.0, 1.0, 0.5])
    bound = torch.tensor([0.3, 0.1])
    a = _pgd(channel_mask=[2, 0], bound=bound.tolist(), history_std=std, history_mean=[1.0, 0.0, -1.0])
    td = _td()
    c = torch.randn(6, H, P, generator=torch.Generator().manual_seed(1))
    adv = a.maximize(lambda h_adv: (c * h_adv).sum(dim=(1, 2)), td)
    expected = td["history"].clone()
    expected[..., 0] += bound[0] * std[0] * c[..., 0].sign()  # channel_mask is kept sorted: [0, 2]
    expected[..., 2] += bound[1] * std[2] * c[..., 2].sign()
    torch.testing.assert_close(adv, expected, rtol=0, atol=1e-6)
    assert not adv.requires_grad


@pytest.mark.parametrize("norm", ["sign", "l2"])
def test_unmasked_channels_and_unflagged_rows_are_bit_exact(norm: str) -> None:
    a = _pgd(channel_mask=[1], norm=norm, restarts=2)
    td = _td()
    h = td["history"]
    h[0, 0, 0] = -0.0  # a signed zero survives too
    td.set(keys.ADV_MASK, torch.tensor([True, False, True, False, True, True]))
    c = torch.randn(6, H, P)
    adv = a.maximize(lambda x: (c * x).sum(dim=(1, 2)) - (x - h).pow(2).sum(dim=(1, 2)), td)
    bits = lambda t: t.view(torch.int32)  # noqa: E731
    assert torch.equal(bits(adv[..., [0, 2]]), bits(h[..., [0, 2]]))
    assert torch.equal(bits(adv[[1, 3]]), bits(h[[1, 3]]))
    assert (adv[[0, 2, 4, 5], :, 1] != h[[0, 2, 4, 5], :, 1]).all()


def test_each_sample_is_maximised_on_its_own() -> None:
    """Per-sample gradients from one backward: a row's answer is the one it gets alone, and
    backtracking settles on the interior maximiser δ = c/6 of ⟨c, δ⟩ − 3‖δ‖² (where |c/6| < b)."""
    a = _pgd(random_start=False, steps=60).to(torch.float64)  # float64: 𝒥 resolves δ to 1e-8
    td = _td(n=4, dtype=torch.float64)
    c = torch.randn(4, H, P, generator=torch.Generator().manual_seed(2), dtype=torch.float64)

    def cost_of(rows):
        return lambda x: (c[rows] * x).sum(dim=(1, 2)) - 3.0 * (x - td["history"][rows]).pow(2).sum(dim=(1, 2))

    full = a.maximize(cost_of(slice(None)), td)
    for i in range(4):
        torch.testing.assert_close(a.maximize(cost_of([i]), td[[i]]), full[[i]], rtol=0, atol=1e-12)
    inside = c.abs() < 2.9
    assert inside.float().mean() > 0.5
    torch.testing.assert_close((full - td["history"])[inside], (c / 6)[inside], atol=1e-7, rtol=0)


def _lq_problem(F: int = 3, seed: int = 0):
    """A linear forecaster, the unconstrained lq_tracking controller and λa large: 𝒥_i is a
    concave quadratic in δ_i."""
    torch.manual_seed(seed)
    dtype = torch.float64
    fore = make("forecaster", "mlp", history_len=H, in_channels=1, horizon=F, out_channels=1, num_layers=1).to(dtype)
    with torch.no_grad():
        for p in fore.parameters():
            p.normal_(0, 0.4)
    ctrl = make("controller", "lq_tracking", A=[[1.0]], B=[[-1.0]], Q=[[1.0]], R=[[1.0]], horizon=F)
    g = torch.Generator().manual_seed(seed + 1)
    n = 5
    td = TensorDict(history=torch.randn(n, H, 1, generator=g, dtype=dtype),
                    future=torch.randn(n, F, 1, generator=g, dtype=dtype),
                    x0=torch.randn(n, 1, generator=g, dtype=dtype), batch_size=[n])
    return fore, ctrl, td


def test_pgd_finds_the_box_constrained_best_response_of_a_concave_quadratic() -> None:
    fore, ctrl, td = _lq_problem()
    bound = 0.375  # exact in float32, the dtype the bound is stored in
    game = GameCost(fore, None, ctrl, lambda_f=1.0, lambda_a=6.0)
    h = td["history"]

    def cost(history_adv):
        return game.terms(td, history_adv)["total"]

    # 𝒥_i(h_i + δ) = ½ δᵀ Q_i δ + g_iᵀ δ + c_i exactly (a quadratic): read Q_i, g_i off autograd
    from torch.autograd.functional import hessian, jacobian

    total = lambda d: cost(h + d.reshape(h.shape)).sum()  # noqa: E731
    d0 = torch.zeros(h.numel(), dtype=h.dtype)
    Hs = hessian(total, d0).reshape(5, H, 5, H)
    gs = jacobian(total, d0).reshape(5, H)
    pgd = _pgd_1ch(bound, steps=100)
    adv = pgd.maximize(cost, td)
    found = (adv - h)[..., 0]
    assert (found.abs() <= bound + 1e-12).all()
    n_active = 0
    for i in range(5):
        Q = Hs[i, :, i, :].numpy()
        assert np.linalg.eigvalsh(Q).max() < 0  # concave: a unique maximiser
        d = cp.Variable(H)
        prob = cp.Problem(cp.Maximize(0.5 * cp.quad_form(d, cp.psd_wrap(-Q)) * -1 + gs[i].numpy() @ d),
                          [cp.abs(d) <= bound])
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        ref = d.value
        n_active += int((np.abs(ref) > bound - 1e-6).sum())
        np.testing.assert_allclose(found[i].numpy(), ref, atol=1e-6)
        val = lambda x: 0.5 * x @ Q @ x + gs[i].numpy() @ x  # noqa: E731
        assert val(found[i].numpy()) >= val(ref) - 1e-10
    assert 0 < n_active < 5 * H  # the test covers active and free coordinates both


def _pgd_1ch(bound, **kw):
    return make("adversary", "pgd", history_len=H, in_channels=1, bound=bound, **kw).to(torch.float64)


def test_restarts_keep_each_samples_best_and_the_seed_reproduces() -> None:
    """A cost with two peaks in one coordinate (z = −0.4 and the higher z = +0.4): a restart
    finds the one on its side of 0, and with restarts each sample keeps its best run. The
    generator continues across calls, so R single-restart calls see the same starts as one
    call with R restarts."""
    td = _td(n=32)
    h = td["history"]

    def cost(x):
        z = x - h
        return -((z[:, 0, 0].abs() - 0.4) ** 2) + 0.05 * z[:, 0, 0] - z[:, 1:].pow(2).sum(dim=(1, 2))

    R = 12
    single = _pgd(steps=20, seed=1)
    runs = torch.stack([single.maximize(cost, td) for _ in range(R)])  # [R, N, H, P]
    many = _pgd(steps=20, restarts=R, seed=1).maximize(cost, td)
    values = torch.stack([cost(r) for r in runs])
    best = runs[values.argmax(dim=0), torch.arange(32)]
    torch.testing.assert_close(many, best, rtol=0, atol=0)
    assert (values.min(dim=0).values < 0.0).any()  # some runs did end on the lower peak
    torch.testing.assert_close((many - h)[:, 0, 0], torch.full((32,), 0.4 + 0.025), atol=1e-3, rtol=0)
    torch.testing.assert_close(_pgd(steps=20, restarts=R, seed=1).maximize(cost, td), many, rtol=0, atol=0)


def test_the_attack_never_scores_below_no_attack() -> None:
    """One random-start step cannot reach the maximiser δ = 0 of −‖δ‖²; δ = 0 is a candidate anyway."""
    td = _td()
    h = td["history"]
    cost = lambda x: -(x - h).pow(2).sum(dim=(1, 2))  # noqa: E731
    adv = _pgd(steps=1, adaptive=False).maximize(cost, td)
    assert torch.equal(adv, h)


def test_no_parameter_gradient_is_accumulated() -> None:
    fore, ctrl, td = _lq_problem()
    game = GameCost(fore, _pgd_1ch(0.3), ctrl, lambda_f=1.0, lambda_a=6.0)
    game.adversary.maximize(lambda x: game.terms(td, x)["total"], td)
    assert all(p.grad is None for p in fore.parameters())
    with torch.no_grad():  # the attack runs with gradients enabled even here
        adv = game.adversary.maximize(lambda x: game.terms(td, x)["total"], td)
    assert (adv != td["history"]).any()


def test_bad_arguments_are_named() -> None:
    with pytest.raises(InvalidInputError, match="needs a bound"):
        make("adversary", "pgd", history_len=H, in_channels=P)
    with pytest.raises(InvalidInputError, match="steps must be a positive integer"):
        _pgd(steps=0)
    with pytest.raises(InvalidInputError, match="norm must be one of"):
        _pgd(norm="linf")
    with pytest.raises(InvalidInputError, match="seed must be an integer"):
        _pgd(seed=1.5)
    assert _pgd(seed=np.int64(3)).seed == 3  # a seed derived with numpy is fine
    with pytest.raises(ShapeError, match="step_size"):
        _pgd(channel_mask=[0, 1], step_size=[0.1, 0.2, 0.3])
    a = _pgd()
    with pytest.raises(InvalidInputError, match="needs that cost"):
        a(_td())
    with pytest.raises(ShapeError, match=r"per-sample cost \[N\] = \[6\]"):
        a.maximize(lambda x: x.sum(), _td())
    td = _td().set(keys.ADV_MASK, torch.ones(6))
    with pytest.raises(ShapeError, match="adv_mask"):
        a.maximize(lambda x: x.sum(dim=(1, 2)), td)
    assert a.per_sample and not list(a.parameters())


@pytest.mark.parametrize("norm,adaptive", [("sign", True), ("l2", True), ("sign", False)])
def test_stacked_restarts_follow_the_same_paths_as_restarts_one_after_another(norm: str, adaptive: bool) -> None:
    """With a cost that takes R stacked copies of the batch the restarts ascend in one batch;
    every step is per row, so the result is bit for bit that of the restarts run in turn (the
    two-peak cost of the restart test, where the restarts disagree)."""
    td = _td(n=16)
    h = td["history"]
    calls = {"rows": []}

    def cost(x):
        calls["rows"].append(x.shape[0])
        z = x - h.repeat(x.shape[0] // h.shape[0], 1, 1)
        return -((z[:, 0, 0].abs() - 0.4) ** 2) + 0.05 * z[:, 0, 0] - z[:, 1:].pow(2).sum(dim=(1, 2))

    kw = dict(steps=15, restarts=4, seed=3, norm=norm, adaptive=adaptive)
    one_by_one = _pgd(**kw).maximize(cost, td)
    assert set(calls["rows"]) == {16}
    calls["rows"].clear()
    together = _pgd(**kw).maximize(cost, td, stacked=True)
    assert 64 in calls["rows"]  # the four restarts were scored as one batch
    assert torch.equal(together, one_by_one)


def test_game_cost_stacks_restarts_with_the_same_result() -> None:
    """GameCost's cost takes stacked copies (its inputs repeated, the clean rows kept clean):
    its best response equals the one with restarts in turn (lq_tracking is row-independent)."""
    fore, ctrl, td = _lq_problem()
    td.set(keys.ADV_MASK, torch.tensor([True, False, True, True, False]))
    results = []
    for stacked in (False, True):
        game = GameCost(fore, _pgd_1ch(0.3, steps=12, restarts=3, seed=5), ctrl, lambda_f=1.0, lambda_a=0.5)
        game.stack_restarts = stacked
        results.append(game.perturbed_history(td))
    assert torch.equal(results[0], results[1])
    assert torch.equal(results[1][~td[keys.ADV_MASK]], td["history"][~td[keys.ADV_MASK]])
    assert (results[1] != td["history"]).any()
