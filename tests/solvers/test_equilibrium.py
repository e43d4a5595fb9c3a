"""check_equilibrium on games whose Hessians are known: constructed quadratics, a custom
autograd Function without second derivatives, and a small neural game against a dense Hessian."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict

from robustgame import check_equilibrium
from robustgame.solvers._hvp import lanczos_extremes


def _orthogonal(n: int, gen: torch.Generator) -> torch.Tensor:
    q, _ = torch.linalg.qr(torch.randn(n, n, generator=gen, dtype=torch.float64))
    return q


def quadratic_game(nf: int, na: int, a_eigs: torch.Tensor, c_eigs: torch.Tensor, b_diag: torch.Tensor, seed: int = 0):
    """𝒥 = ½(x−x*)ᵀA(x−x*) + (x−x*)ᵀB(y−y*) − ½(y−y*)ᵀC(y−y*), with A = U diag(a) Uᵀ,
    C = V diag(c) Vᵀ and B = U [diag(b) 0] Vᵀ, so that H_ff = A, H_aa = −C and the Schur
    complement A + B C⁻¹ Bᵀ = U diag(a + b²/c) Uᵀ (first min(nf, na) entries) are all known."""
    gen = torch.Generator().manual_seed(seed)
    U, V = _orthogonal(nf, gen), _orthogonal(na, gen)
    A = U @ torch.diag(a_eigs) @ U.T
    C = V @ torch.diag(c_eigs) @ V.T
    core = torch.zeros(nf, na, dtype=torch.float64)
    k = min(nf, na)
    core[range(k), range(k)] = b_diag[:k]
    B = U @ core @ V.T
    xs = torch.randn(nf, generator=gen, dtype=torch.float64)
    ys = torch.randn(na, generator=gen, dtype=torch.float64)
    # parameters split in two tensors per player, to exercise multi-tensor parameter sets
    x = [torch.nn.Parameter(xs[: nf // 2].clone()), torch.nn.Parameter(xs[nf // 2:].clone())]
    y = TensorDict({"w": torch.nn.Parameter(ys.clone())}, batch_size=[])

    def closure() -> torch.Tensor:
        dx = torch.cat(x) - xs
        dy = y["w"] - ys
        return 0.5 * dx @ A @ dx + dx @ B @ dy - 0.5 * dy @ C @ dy

    schur = a_eigs.clone()
    schur[:k] += b_diag[:k] ** 2 / c_eigs[:k]
    truth = {"A": A, "C": C, "S": A + B @ torch.linalg.solve(C, B.T), "schur_eigs": schur}
    return closure, x, y, truth


@pytest.mark.parametrize("method, nf, na", [("double_backward", 90, 60), ("finite_difference", 40, 30)])
def test_lanczos_eigenvalues_match_eigvalsh(method: str, nf: int, na: int) -> None:
    a = torch.linspace(-1.0, 2.0, nf, dtype=torch.float64)  # the negative ones are among the coupled first na
    c = torch.linspace(0.5, 3.0, na, dtype=torch.float64)
    b = torch.full((na,), 2.0, dtype=torch.float64)  # b²/c ≥ 4/3 lifts every coupled direction
    closure, x, y, truth = quadratic_game(nf, na, a, c, b)
    before = [t.detach().clone() for t in x] + [y["w"].detach().clone()]
    r = check_equilibrium(closure, x, y, method=method, dense_max_dim=0)
    assert r.method == method and r.eig_method == "lanczos" and r.lanczos_converged
    ea, ec, es = (torch.linalg.eigvalsh(truth[k]) for k in ("A", "C", "S"))
    assert r.hess_min_eig == pytest.approx(ea[0].item(), abs=1e-4)
    assert r.hess_min_spectrum[1] == pytest.approx(ea[-1].item(), abs=1e-4)
    assert r.hess_max_eig == pytest.approx(-ec[0].item(), abs=1e-4)
    assert r.hess_max_spectrum[0] == pytest.approx(-ec[-1].item(), abs=1e-4)
    assert r.schur_min_eig == pytest.approx(es[0].item(), abs=1e-4)
    assert es[0].item() == pytest.approx(truth["schur_eigs"].min().item())  # the construction is right
    # the point is stationary, H_ff is indefinite, the Schur complement is not: minimax, not Nash
    assert r.first_order and not r.is_local_nash and r.is_local_minimax
    after = [t.detach() for t in x] + [y["w"].detach()]
    assert all(torch.equal(p, q) for p, q in zip(before, after))  # parameters left exactly as they were


def test_dense_path_and_an_indefinite_maximiser_block() -> None:
    nf, na = 6, 5
    a = torch.tensor([0.5, 1.0, 1.5, 2.0, 2.5, 3.0], dtype=torch.float64)
    c = torch.tensor([-0.7, 0.5, 1.0, 2.0, 3.0], dtype=torch.float64)  # H_aa has eigenvalue +0.7
    closure, x, y, truth = quadratic_game(nf, na, a, c, torch.ones(na, dtype=torch.float64))
    r = check_equilibrium(closure, x, y)
    assert r.eig_method == "dense"
    assert r.hess_min_eig == pytest.approx(0.5, abs=1e-10)
    assert r.hess_max_eig == pytest.approx(0.7, abs=1e-10)
    assert r.schur_min_eig is None and not r.is_local_minimax and not r.is_local_nash
    assert any("not negative definite" in n for n in r.notes)


def test_report_is_json_serialisable() -> None:
    x = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    y = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    r = check_equilibrium(lambda: (x**2).sum() - (y**2).sum() + (x * y).sum(), [x], [y])
    d = json.loads(json.dumps(r.to_dict()))
    assert d["verdict"] == "local Nash, local minimax"
    assert d["grad_norm_min_rel"] is None  # ‖θ‖ = 0: undefined, not inf
    assert d["tolerances"]["eig_rtol"] == r.tolerances["eig_rtol"]
    assert "local Nash" in str(r)


class _SquareNoSecondDerivative(torch.autograd.Function):
    """x² whose backward is computed outside autograd: its second derivative silently vanishes."""

    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return x**2

    @staticmethod
    def backward(ctx, g):
        (x,) = ctx.saved_tensors
        return (2.0 * x * g).detach()


def test_auto_detects_a_closure_without_second_derivatives() -> None:
    """Double backward runs but misses H_ff = 2 (it would report 0); the probe against
    central differences catches that and the check switches to finite differences."""
    x = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    y = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    closure = lambda: _SquareNoSecondDerivative.apply(x).sum() - (y**2).sum() + 3 * (x * y).sum()  # noqa: E731
    naive = check_equilibrium(closure, [x], [y], method="double_backward")
    assert naive.hess_min_eig == pytest.approx(0.0, abs=1e-12)  # what trusting double backward gives
    r = check_equilibrium(closure, [x], [y])
    assert r.method == "finite_difference" and "disagreed" in r.method_reason
    assert r.hess_min_eig == pytest.approx(2.0, abs=1e-6)
    assert r.hess_max_eig == pytest.approx(-2.0, abs=1e-6)
    assert r.is_local_nash


def test_neural_game_matches_the_dense_hessian() -> None:
    """A small forecaster/adversary game in float64: Lanczos on products vs eigvalsh of the
    Hessian from torch.autograd.functional.hessian (an independent computation)."""
    from torch.func import functional_call

    torch.manual_seed(0)
    f = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2)).double()
    a = torch.nn.Sequential(torch.nn.Linear(4, 6), torch.nn.Tanh(), torch.nn.Linear(6, 4)).double()
    h = torch.randn(32, 4, dtype=torch.float64)
    target = torch.randn(32, 2, dtype=torch.float64)

    def cost(fp: dict, ap: dict) -> torch.Tensor:
        delta = functional_call(a, ap, (h,))
        pred = functional_call(f, fp, (h + delta,))
        return ((pred - target) ** 2).mean() - 0.5 * (delta**2).mean()

    fp = dict(f.named_parameters())
    ap = dict(a.named_parameters())
    r = check_equilibrium(lambda: cost(fp, ap), f, TensorDict.from_module(a), dense_max_dim=0, lanczos_tol=1e-9)
    names_f, names_a = list(fp), list(ap)
    shapes = [fp[n].shape for n in names_f] + [ap[n].shape for n in names_a]
    sizes = [s.numel() for s in shapes]
    theta = torch.cat([t.detach().reshape(-1) for t in list(fp.values()) + list(ap.values())])

    def flat_cost(th: torch.Tensor) -> torch.Tensor:
        parts = list(torch.split(th, sizes))
        views = [p.view(s) for p, s in zip(parts, shapes)]
        k = len(names_f)
        return cost(dict(zip(names_f, views[:k])), dict(zip(names_a, views[k:])))

    Hs = torch.autograd.functional.hessian(flat_cost, theta)
    nf = sum(sizes[: len(names_f)])
    ef = torch.linalg.eigvalsh(Hs[:nf, :nf])
    ea = torch.linalg.eigvalsh(Hs[nf:, nf:])
    assert r.num_min_params == nf and r.num_max_params == theta.numel() - nf
    assert r.method == "double_backward"
    assert r.hess_min_eig == pytest.approx(ef[0].item(), abs=1e-4)
    assert r.hess_max_eig == pytest.approx(ea[-1].item(), abs=1e-4)
    assert r.hess_min_spectrum[1] == pytest.approx(ef[-1].item(), abs=1e-4)


def test_lanczos_on_a_known_spectrum() -> None:
    gen = torch.Generator().manual_seed(3)
    n = 400
    Q = _orthogonal(n, gen)
    eigs = torch.cat([torch.tensor([-5.0]), torch.rand(n - 2, generator=gen, dtype=torch.float64), torch.tensor([7.0])])
    M = Q @ torch.diag(eigs.double()) @ Q.T
    res = lanczos_extremes(lambda v: M @ v, n, tol=1e-8)
    assert res.converged and res.iterations < 100  # well-separated ends converge fast
    assert res.smallest == pytest.approx(-5.0, abs=1e-6) and res.largest == pytest.approx(7.0, abs=1e-6)


def test_a_closure_without_graph_is_an_error() -> None:
    from robustgame.errors import InvalidInputError

    x = torch.zeros(2, requires_grad=True)
    y = torch.zeros(2, requires_grad=True)
    with pytest.raises(InvalidInputError, match="no_grad"):
        check_equilibrium(lambda: (x * y).sum().detach(), [x], [y])
