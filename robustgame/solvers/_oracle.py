"""The Hessian oracle of the equilibrium checks: gradients and Hessian-vector products of a
scalar closure in two parameter sets, by double backward or central differences (chosen and
cross-checked by ``method="auto"``), plus the JSON helper of their reports."""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from robustgame.errors import InvalidInputError, SolverFailedError
from robustgame.solvers._hvp import fd_step_size, hvp_double_backward
from robustgame.solvers.base import Closure

__all__ = ["Oracle", "Method", "json_safe"]

Method = Literal["auto", "double_backward", "finite_difference"]


def json_safe(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, dict):
        return {str(k): json_safe(x) for k, x in v.items()}
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return json_safe(v.item())
    return v


class Oracle:
    """Gradients and Hessian-vector products of the closure at the current parameters, on
    flat vectors; the parameters are restored exactly after every finite difference."""

    def __init__(self, closure: Closure, fmin: list[Tensor], amax: list[Tensor], method: Method,
                 fd_eps: float | None, probe_rtol: float, seed: int) -> None:
        self.closure, self.fmin, self.amax = closure, fmin, amax
        self.params = fmin + amax
        self.n_f = sum(t.numel() for t in fmin)
        self.n_a = sum(t.numel() for t in amax)
        self.dtype = fmin[0].dtype
        self.device = fmin[0].device
        self.count = 0
        self._graph_grads: list[Tensor] | None = None
        loss = self._loss()
        self.game_cost = loss.item()
        self.method, self.reason = method, "requested"
        if method == "finite_difference":
            self.grad = self._flat_grad(loss)
        else:
            try:
                grads = torch.autograd.grad(loss, self.params, create_graph=True, allow_unused=True,
                                            materialize_grads=True)
                self.grad = torch.cat([g.detach().reshape(-1) for g in grads])
                self._graph_grads = list(grads)
            except RuntimeError as exc:
                if method == "double_backward":
                    raise SolverFailedError(f"double backward of the closure failed: {exc}; use "
                                            f"method='finite_difference' or 'auto'") from exc
                self.grad = self._flat_grad(self._loss())
                self.method = "finite_difference"
                self.reason = f"the closure has no graph for second derivatives ({exc})"
            if self.method != "finite_difference":
                self.method = "double_backward"
                if method == "auto":
                    self._probe(fd_eps, probe_rtol, seed)
        scale = torch.cat([p.detach().reshape(-1) for p in self.params]).norm().item() / math.sqrt(self.n_f + self.n_a)
        self.fd_h = fd_eps if fd_eps is not None else fd_step_size(self.dtype, scale)

    def _loss(self) -> Tensor:
        loss = self.closure()
        if not isinstance(loss, Tensor) or loss.numel() != 1:
            raise InvalidInputError("the closure must return the scalar game cost as a tensor")
        loss = loss.reshape(())
        if not torch.isfinite(loss):
            raise SolverFailedError(f"the closure returned {loss.item()} at the point being checked")
        if not loss.requires_grad:
            raise InvalidInputError("the closure's value does not depend on the parameters (requires_grad=False); "
                                    "is it evaluated under torch.no_grad()?")
        return loss

    def _flat_grad(self, loss: Tensor) -> Tensor:
        grads = torch.autograd.grad(loss, self.params, allow_unused=True, materialize_grads=True)
        return torch.cat([g.reshape(-1) for g in grads]).detach()

    def _split(self, v: Tensor) -> list[Tensor]:
        return self._split_as(v, self.params)

    @staticmethod
    def _split_as(v: Tensor, params: list[Tensor]) -> list[Tensor]:
        out, i = [], 0
        for p in params:
            out.append(v[i:i + p.numel()].view_as(p))
            i += p.numel()
        return out

    def hvp_db(self, v: Tensor) -> Tensor:
        assert self._graph_grads is not None
        self.count += 1
        return torch.cat([h.reshape(-1) for h in hvp_double_backward(self._graph_grads, self.params, self._split(v))])

    def hvp_fd(self, v: Tensor, h: float | None = None) -> Tensor:
        self.count += 1
        vn = v.norm().item()
        if vn == 0.0:
            return torch.zeros_like(v)
        eps = (h if h is not None else self.fd_h) / vn
        saved = [p.detach().clone() for p in self.params]
        pieces = self._split(v)
        try:
            with torch.no_grad():
                for p, d in zip(self.params, pieces):
                    p.add_(d, alpha=eps)
            g_plus = self._flat_grad(self._loss())
            with torch.no_grad():
                for p, s, d in zip(self.params, saved, pieces):
                    p.copy_(s).add_(d, alpha=-eps)
            g_minus = self._flat_grad(self._loss())
        finally:
            with torch.no_grad():
                for p, s in zip(self.params, saved):
                    p.copy_(s)  # bit-exact restore: no drift from ± steps
        return (g_plus - g_minus) / (2.0 * eps)

    def hvp(self, v: Tensor) -> Tensor:
        """H v for a flat v ``[n_f + n_a]``."""
        return self.hvp_db(v) if self.method == "double_backward" else self.hvp_fd(v)

    def hvp_blocks(self, v_f: Tensor | None, v_a: Tensor | None, want: str = "fa") -> tuple[Tensor | None, Tensor | None]:
        """The blocks of ``H [v_f; v_a]`` named in ``want`` (``"f"``, ``"a"`` or ``"fa"``), where
        ``None`` stands for a zero block: ``(H_ff v_f + H_fa v_a, H_af v_f + H_aa v_a)``, with
        None in place of a block not wanted. One product, counted as one.

        By double backward, a zero block's gradients are left out of the backward pass and
        only the wanted players' parameters are differentiated, which prunes the graph:
        ``H_ff v`` does not back-propagate through the maximiser's gradient, nor accumulate
        its parameters' second derivatives. The values are those of :meth:`hvp` on the full
        vector (adding a zero and an unused branch change no bit)."""
        if self.method != "double_backward":
            dev, dt = self.device, self.dtype
            full = torch.cat([torch.zeros(self.n_f, dtype=dt, device=dev) if v_f is None else v_f,
                              torch.zeros(self.n_a, dtype=dt, device=dev) if v_a is None else v_a])
            hv = self.hvp_fd(full)
            return (hv[:self.n_f] if "f" in want else None), (hv[self.n_f:] if "a" in want else None)
        assert self._graph_grads is not None
        self.count += 1
        k = len(self.fmin)
        grads: list[Tensor] = []
        vecs: list[Tensor] = []
        for block, g, params in ((v_f, self._graph_grads[:k], self.fmin), (v_a, self._graph_grads[k:], self.amax)):
            if block is not None:
                grads += g
                vecs += self._split_as(block, params)
        wrt = (self.fmin if "f" in want else []) + (self.amax if "a" in want else [])
        out = hvp_double_backward(grads, wrt, vecs) if grads else [torch.zeros_like(w) for w in wrt]
        flat_f = torch.cat([h.reshape(-1) for h in out[:k]]) if "f" in want else None
        flat_a = torch.cat([h.reshape(-1) for h in out[len(out) - len(self.amax):]]) if "a" in want else None
        return flat_f, flat_a

    def _probe(self, fd_eps: float | None, rtol: float, seed: int) -> None:
        # a backward that is not itself differentiable (a custom autograd Function computing it
        # outside autograd) gives second derivatives that silently miss terms; compare one
        # product with central differences to catch that
        gen = torch.Generator(device="cpu").manual_seed(seed + 1)
        v = torch.randn(self.n_f + self.n_a, generator=gen, dtype=torch.float64).to(self.dtype).to(self.device)
        scale = torch.cat([p.detach().reshape(-1) for p in self.params]).norm().item() / math.sqrt(v.numel())
        h = fd_eps if fd_eps is not None else fd_step_size(self.dtype, scale)
        if not any(g.requires_grad for g in self._graph_grads or []):
            hv_db = torch.zeros_like(v)
        else:
            hv_db = self.hvp_db(v)
        hv_fd = self.hvp_fd(v, h)
        hv_fd2 = self.hvp_fd(v, 2.0 * h)
        # the finite differences moved the parameters in place (and back), which invalidates the
        # graph kept for double backward: build it again at the restored point
        grads = torch.autograd.grad(self._loss(), self.params, create_graph=True, allow_unused=True,
                                    materialize_grads=True)
        self._graph_grads = list(grads)
        diff = (hv_db - hv_fd).norm().item()
        size = max(hv_db.norm().item(), hv_fd.norm().item())
        # how far central differences can be trusted here (rounding, truncation): the spread
        # between two step sizes; double backward is overruled only by a clearly larger gap
        fd_spread = (hv_fd - hv_fd2).norm().item()
        if size > 0 and diff > max(rtol * size, 10.0 * fd_spread):
            self.method = "finite_difference"
            self._graph_grads = None
            self.reason = (f"double backward disagreed with central differences along a random direction "
                           f"(relative difference {diff / size:.2e} > {rtol:g}, central differences "
                           f"self-consistent to {fd_spread / size:.1e}): the closure's backward is not fully "
                           f"twice differentiable")
        else:
            rel = 0.0 if size == 0 else diff / size
            spread = 0.0 if size == 0 else fd_spread / size
            self.reason = (f"double backward is available and consistent with central differences along a "
                           f"random direction (rel. diff {rel:.1e}; central differences' own spread {spread:.1e})")
