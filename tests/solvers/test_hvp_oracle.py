"""The pieces the equilibrium checks are built from, against independent computations: the
block-structured products of the Hessian oracle against full products, Lanczos against a
plain reference implementation (stacked basis, dense eigendecomposition of T every step), and
the tridiagonal eigensolver against a dense one."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from robustgame.solvers._hvp import _tridiagonal_extremes, lanczos_extremes
from robustgame.solvers._oracle import Oracle

#: the relative tolerance within which the reports' eigenvalues may move from the reference
#: implementation: the eigensolver of T and the basis storage differ only in rounding
RTOL = 1e-10


def _net_game(dtype=torch.float64):
    """A small forecaster/adversary game with two tensors per player (weights and biases), and
    its cost as a function of all parameters in one flat vector (for a dense Hessian)."""
    from torch.func import functional_call

    torch.manual_seed(0)
    f = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2)).to(dtype)
    a = torch.nn.Sequential(torch.nn.Linear(4, 6), torch.nn.Tanh(), torch.nn.Linear(6, 4)).to(dtype)
    h = torch.randn(32, 4, dtype=dtype)
    target = torch.randn(32, 2, dtype=dtype)
    fp, ap = dict(f.named_parameters()), dict(a.named_parameters())

    def cost(fd: dict, ad: dict) -> torch.Tensor:
        delta = functional_call(a, ad, (h,))
        return ((functional_call(f, fd, (h + delta,)) - target) ** 2).mean() - 0.5 * (delta ** 2).mean()

    shapes = [t.shape for t in list(fp.values()) + list(ap.values())]

    def flat(th: torch.Tensor) -> torch.Tensor:
        views = [p.view(s) for p, s in zip(torch.split(th, [s.numel() for s in shapes]), shapes)]
        return cost(dict(zip(fp, views[:len(fp)])), dict(zip(ap, views[len(fp):])))

    return (lambda: cost(fp, ap)), list(fp.values()), list(ap.values()), flat


@pytest.mark.parametrize("method", ["double_backward", "finite_difference"])
def test_hvp_blocks_equal_the_blocks_of_the_full_product(method: str) -> None:
    closure, fp, ap, flat = _net_game()
    orc = Oracle(closure, fp, ap, method, None, 0.1, 0)
    nf, na = orc.n_f, orc.n_a
    gen = torch.Generator().manual_seed(1)
    vf = torch.randn(nf, generator=gen, dtype=torch.float64)
    va = torch.randn(na, generator=gen, dtype=torch.float64)
    zf, za = torch.zeros(nf, dtype=torch.float64), torch.zeros(na, dtype=torch.float64)
    cases = [(vf, None), (None, va), (vf, va)]
    for bf, ba in cases:
        full = orc.hvp(torch.cat([zf if bf is None else bf, za if ba is None else ba]))
        for want in ("f", "a", "fa"):
            before = orc.count
            hf, ha = orc.hvp_blocks(bf, ba, want)
            assert orc.count == before + 1
            assert (hf is None) == ("f" not in want) and (ha is None) == ("a" not in want)
            for got, ref in ((hf, full[:nf]), (ha, full[nf:])):
                if got is None:
                    continue
                if method == "double_backward":  # leaving out zero blocks and unwanted inputs changes no bit
                    assert torch.equal(got, ref)
                else:
                    torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-12)
    # and against the dense Hessian, an independent computation
    theta = torch.cat([p.detach().reshape(-1) for p in fp + ap])
    Hd = torch.autograd.functional.hessian(flat, theta)
    hf, ha = orc.hvp_blocks(vf, None, "fa")
    tol = 1e-10 if method == "double_backward" else 1e-5
    torch.testing.assert_close(hf, Hd[:nf, :nf] @ vf, rtol=tol, atol=tol)
    torch.testing.assert_close(ha, Hd[nf:, :nf] @ vf, rtol=tol, atol=tol)


def test_hvp_blocks_of_a_player_without_second_derivatives_are_zero() -> None:
    x = torch.nn.Parameter(torch.tensor([1.0, 2.0], dtype=torch.float64))
    y = torch.nn.Parameter(torch.tensor([0.5], dtype=torch.float64))
    orc = Oracle(lambda: (x ** 2).sum() + 3.0 * y.sum(), [x], [y], "double_backward", None, 0.1, 0)
    hf, ha = orc.hvp_blocks(None, torch.ones(1, dtype=torch.float64), "fa")
    assert torch.equal(hf, torch.zeros(2, dtype=torch.float64)) and torch.equal(ha, torch.zeros(1, dtype=torch.float64))
    hf, _ = orc.hvp_blocks(torch.tensor([1.0, -1.0], dtype=torch.float64), None, "f")
    assert torch.equal(hf, torch.tensor([2.0, -2.0], dtype=torch.float64))


def _reference_lanczos(matvec, dim, tol, max_iter, need, seed):
    """The textbook loop: the basis stacked anew every step, T decomposed densely every step."""
    gen = torch.Generator(device="cpu").manual_seed(seed)
    q = torch.randn(dim, generator=gen, dtype=torch.float64)
    basis = [q / q.norm()]
    alphas, betas = [], []
    for j in range(min(max_iter, dim)):
        w = matvec(basis[-1]).to(torch.float64)
        alphas.append(float(torch.dot(basis[-1], w)))
        Q = torch.stack(basis)
        for _ in range(2):
            w = w - Q.T @ (Q @ w)
        beta = float(w.norm())
        T = np.diag(alphas) + np.diag(betas, 1) + np.diag(betas, -1)
        theta, S = np.linalg.eigh(T)
        lo, hi = theta[0], theta[-1]
        r_lo, r_hi = abs(beta * S[-1, 0]), abs(beta * S[-1, -1])
        scale = max(abs(lo), abs(hi), 1e-300)
        invariant = beta <= 1e-12 * scale * max(1.0, math.sqrt(dim)) or j == dim - 1
        if invariant or all((r_lo if e == "smallest" else r_hi) <= tol * scale for e in need):
            return lo, hi, len(alphas), True
        betas.append(beta)
        basis.append(w / beta)
    return lo, hi, len(alphas), False


def _hessian_like(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Generator]:
    """A Hessian-like symmetric ``[n, n]`` (a crowded bulk in [−0.3, 4.7] under three large
    eigenvalues 300, 1000, 2.5e4), its eigenvalues, and the generator, for further draws."""
    gen = torch.Generator().manual_seed(seed)
    Q, _ = torch.linalg.qr(torch.randn(n, n, generator=gen, dtype=torch.float64))
    eigs = torch.cat([torch.rand(n - 3, generator=gen, dtype=torch.float64) * 5 - 0.3,
                      torch.tensor([300.0, 1000.0, 2.5e4], dtype=torch.float64)])
    M = Q @ torch.diag(eigs) @ Q.T
    return 0.5 * (M + M.T), eigs, gen


@pytest.mark.parametrize("tol, max_iter, need", [(1e-7, 300, ("smallest", "largest")), (1e-8, 300, ("smallest",)),
                                                 (1e-10, 40, ("smallest", "largest"))])
def test_lanczos_matches_the_reference_loop(tol: float, max_iter: int, need: tuple[str, ...]) -> None:
    """A Hessian-like spectrum (a few large eigenvalues above a crowded bulk whose bottom end is
    slightly negative), where the smallest end converges slowly; with max_iter=40 and
    tol=1e-10 neither run converges and the capped estimates must still agree."""
    n = 500
    M, eigs, gen = _hessian_like(n, seed=4)
    got = lanczos_extremes(lambda v: M @ v, n, tol=tol, max_iter=max_iter, need=need, seed=2)
    lo, hi, its, conv = _reference_lanczos(lambda v: M @ v, n, tol, max_iter, need, 2)
    assert got.iterations == its and got.converged == conv
    assert conv == (max_iter == 300) and its >= 40  # many steps compared
    assert got.smallest == pytest.approx(lo, rel=RTOL) and got.largest == pytest.approx(hi, rel=RTOL)
    if conv:
        assert got.largest == pytest.approx(2.5e4, rel=1e-9)
        assert got.smallest == pytest.approx(eigs.min().item(), abs=tol * 2.5e4)


@pytest.mark.parametrize("m", [1, 2, 7, 120, 300])
def test_tridiagonal_extremes_match_a_dense_eigendecomposition(m: int) -> None:
    rng = np.random.default_rng(m)
    d = rng.standard_normal(m) * np.logspace(0, 4, m)  # graded, as Lanczos' T with a wide spectrum
    e = np.abs(rng.standard_normal(m - 1)) * 10
    (lo, hi), (s_lo, s_hi) = _tridiagonal_extremes(d.tolist(), e.tolist())
    theta, S = np.linalg.eigh(np.diag(d) + np.diag(e, 1) + np.diag(e, -1))
    scale = np.abs(theta).max()
    assert abs(lo - theta[0]) <= 1e-13 * scale and abs(hi - theta[-1]) <= 1e-13 * scale
    assert abs(abs(s_lo[-1]) - abs(S[-1, 0])) <= 1e-10 and abs(abs(s_hi[-1]) - abs(S[-1, -1])) <= 1e-10


def test_default_lanczos_tolerance_resolves_the_verdict_to_a_tenth_of_its_tolerance() -> None:
    """With the checks' default (eig_rtol / 10) the smallest Ritz value of a Hessian-like
    spectrum (a slightly negative crowded bulk under a few large eigenvalues) is within a tenth
    of the verdict's tolerance eig_rtol·λ_max of the true smallest eigenvalue."""
    from robustgame.errors import InvalidInputError
    from robustgame.solvers._hvp import verdict_lanczos_tol

    eig_rtol = 1e-4
    tol = verdict_lanczos_tol(None, eig_rtol)
    assert tol == pytest.approx(1e-5) and verdict_lanczos_tol(3e-7, eig_rtol) == 3e-7
    with pytest.raises(InvalidInputError, match="lanczos_tol"):
        verdict_lanczos_tol(0.0, eig_rtol)
    n = 500
    M, eigs, gen = _hessian_like(n, seed=5)
    got = lanczos_extremes(lambda v: M @ v, n, tol=tol, need=("smallest",), seed=1)
    assert got.converged
    assert abs(got.smallest - eigs.min().item()) <= 0.1 * eig_rtol * 2.5e4


def test_ritz_vector_and_a_warm_start() -> None:
    """The returned Ritz vector of the smallest end is an eigenvector to its residual bound;
    started from it, a perturbed operator's run converges in fewer steps to that operator's own
    smallest eigenvalue (a warm start must not bias the answer)."""
    from robustgame.errors import InvalidInputError

    n = 400
    M, eigs, gen = _hessian_like(n, seed=6)
    cold = lanczos_extremes(lambda v: M @ v, n, tol=1e-7, need=("smallest",), seed=1, ritz_vector=True)
    v = cold.vector_smallest
    assert v is not None and v.norm().item() == pytest.approx(1.0)
    assert (M @ v - cold.smallest * v).norm().item() <= 1.01 * cold.residual_smallest + 1e-9
    # a nearby operator (as S = H_ff + a PSD term is to H_ff): a small PSD update
    P = torch.randn(n, 20, generator=gen, dtype=torch.float64)
    M2 = M + 0.02 * P @ P.T
    truth = torch.linalg.eigvalsh(M2)[0].item()
    again = lanczos_extremes(lambda x: M2 @ x, n, tol=1e-7, need=("smallest",), seed=2)
    warm = lanczos_extremes(lambda x: M2 @ x, n, tol=1e-7, need=("smallest",), seed=2, start=v)
    assert again.converged and warm.converged
    assert warm.iterations < again.iterations
    for res in (again, warm):
        assert abs(res.smallest - truth) <= 1e-7 * 2.5e4
    with pytest.raises(InvalidInputError, match="start"):
        lanczos_extremes(lambda x: M2 @ x, n, start=torch.zeros(n))
