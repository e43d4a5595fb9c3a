"""The linear-quadratic MPC problem that every controller solves, and its cost.

Index convention. Given the initial state x_0 and a reference r_1..r_F:

    minimise   Σ_{t=1..F-1} (C x_t − r_t)ᵀ Q (C x_t − r_t) + (C x_F − r_F)ᵀ Q_F (C x_F − r_F)
               + Σ_{t=0..F-1} u_tᵀ R u_t
    subject to x_{t+1} = A x_t + B u_t + E r_{t+1}        t = 0..F-1
               u_min ≤ u_t ≤ u_max                        t = 0..F-1
               x_min ≤ x_t ≤ x_max                        t = 1..F

Tensors: x0 ``[N, n]``; reference ``[N, F, q]`` with ``reference[:, t-1] = r_t``; planned
states ``[N, F+1, n]`` with ``x[:, 0] = x0``; controls ``[N, F, m]`` with ``u[:, t] = u_t``.
C ``[q, n]`` defaults to the identity (q = n), E ``[n, q]`` to zero, Q_F to Q. Each bound is
optional, per channel, and may be ±inf.

State bounds are hard by default: x0 must lie in the box (checked, rows named) and a row
whose state bounds cannot be met is an :class:`~robustgame.errors.InfeasibleProblemError`.
``mpc_qp`` and ``mpc_cvxpylayers`` take ``soft_state_bounds=True`` for an exact L1 penalty
instead (same solution whenever the hard problem is feasible and the penalty is large
enough), for training against adversarial forecasts that can make hard bounds infeasible.

The same cost scores a plan against the *truth* (J^C, :meth:`MPCProblem.control_cost`):
the plan u is rolled out from x0 with the true future as the exogenous input and tracked
against it. ``control_cost`` computes it in condensed form; ``cost(rollout(x0, u, future), u,
future)`` is the plain loop over time steps it is tested against.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import torch
from torch import Tensor

from robustgame._validation import all_finite
from robustgame.errors import InvalidInputError, ShapeError

__all__ = ["MPCProblem", "FIELDS", "as_matrix", "prediction_matrices"]

#: the problem's fields, in the order of :meth:`MPCProblem.create` (and of every controller)
FIELDS = ("A", "B", "Q", "R", "horizon", "u_min", "u_max", "x_min", "x_max", "Qf", "C", "E")

MatrixLike = Tensor | Sequence[Any] | float | int


def as_matrix(value: MatrixLike, name: str, ndim: int = 2) -> Tensor:
    """Convert a tensor, nested list or scalar to a float64 tensor with ``ndim`` dims."""
    t = torch.as_tensor(value, dtype=torch.float64).clone()
    if t.ndim == 0:
        t = t.reshape((1,) * ndim)
    elif t.ndim == 1 and ndim == 2:
        raise ShapeError(f"{name} must be a matrix (nested list or 2-D tensor), got a vector of shape {list(t.shape)}")
    if t.ndim != ndim:
        raise ShapeError(f"{name} must have {ndim} dimensions, got shape {list(t.shape)}")
    return t


def _bound(value: MatrixLike | None, size: int, fill: float, name: str) -> Tensor:
    if value is None:
        return torch.full((size,), fill, dtype=torch.float64)
    t = torch.as_tensor(value, dtype=torch.float64).clone().reshape(-1)
    if t.numel() == 1:
        t = t.expand(size).clone()
    if t.numel() != size:
        raise ShapeError(f"{name} must be a scalar or have {size} entries (one per channel), got {t.numel()}")
    if torch.isnan(t).any():
        raise InvalidInputError(f"{name} contains NaN; use ±inf (or None) for a channel without a bound")
    return t


def _check_psd(M: Tensor, name: str, strict: bool) -> None:
    if not torch.allclose(M, M.T, atol=1e-10, rtol=1e-8):
        raise InvalidInputError(f"{name} must be symmetric, but {name} − {name}ᵀ has max |entry| "
                                f"{(M - M.T).abs().max().item():.3g}; pass (M + Mᵀ)/2")
    lo = torch.linalg.eigvalsh(M).min().item()
    if (strict and lo <= 0) or (not strict and lo < -1e-10):
        kind = "positive definite" if strict else "positive semidefinite"
        raise InvalidInputError(f"{name} must be {kind}; its smallest eigenvalue is {lo:.3g}")


@dataclass
class MPCProblem:
    """Problem data shared by every instance of a batch (see the module docstring).

    Attributes (float64 tensors): A ``[n, n]``, B ``[n, m]``, Q and Qf ``[q, q]``, R ``[m, m]``,
    C ``[q, n]``, E ``[n, q]``, u_min/u_max ``[m]``, x_min/x_max ``[n]``; horizon F.
    """

    A: Tensor
    B: Tensor
    Q: Tensor
    R: Tensor
    horizon: int
    Qf: Tensor
    C: Tensor
    E: Tensor
    u_min: Tensor
    u_max: Tensor
    x_min: Tensor
    x_max: Tensor

    @classmethod
    def create(
        cls,
        A: MatrixLike,
        B: MatrixLike,
        Q: MatrixLike,
        R: MatrixLike,
        horizon: int,
        u_min: MatrixLike | None = None,
        u_max: MatrixLike | None = None,
        x_min: MatrixLike | None = None,
        x_max: MatrixLike | None = None,
        Qf: MatrixLike | None = None,
        C: MatrixLike | None = None,
        E: MatrixLike | None = None,
    ) -> "MPCProblem":
        """Validate and convert user data (tensors, nested lists or scalars)."""
        A_, B_, Q_, R_ = (as_matrix(v, k) for v, k in ((A, "A"), (B, "B"), (Q, "Q"), (R, "R")))
        n = A_.shape[0]
        if A_.shape != (n, n):
            raise ShapeError(f"A must be square [n, n], got {list(A_.shape)}")
        if B_.shape[0] != n:
            raise ShapeError(f"B must be [n, m] = [{n}, m] to match A, got {list(B_.shape)}")
        m = B_.shape[1]
        C_ = torch.eye(n, dtype=torch.float64) if C is None else as_matrix(C, "C")
        if C_.shape[1] != n:
            raise ShapeError(f"C must be [q, n] = [q, {n}] to match A, got {list(C_.shape)}")
        q = C_.shape[0]
        if Q_.shape != (q, q):
            raise ShapeError(f"Q must be [q, q] = [{q}, {q}] (q = rows of C), got {list(Q_.shape)}")
        if R_.shape != (m, m):
            raise ShapeError(f"R must be [m, m] = [{m}, {m}] (m = columns of B), got {list(R_.shape)}")
        Qf_ = Q_.clone() if Qf is None else as_matrix(Qf, "Qf")
        if Qf_.shape != (q, q):
            raise ShapeError(f"Qf must be [q, q] = [{q}, {q}] like Q, got {list(Qf_.shape)}")
        E_ = torch.zeros(n, q, dtype=torch.float64) if E is None else as_matrix(E, "E")
        if E_.shape != (n, q):
            raise ShapeError(f"E must be [n, q] = [{n}, {q}], got {list(E_.shape)}")
        if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 1:
            raise InvalidInputError(f"horizon must be a positive integer, got {horizon!r}")
        for M, name in ((A_, "A"), (B_, "B"), (C_, "C"), (E_, "E")):
            if not torch.isfinite(M).all():
                raise InvalidInputError(f"{name} contains NaN or inf")
        _check_psd(Q_, "Q", strict=False)
        _check_psd(Qf_, "Qf", strict=False)
        _check_psd(R_, "R", strict=True)
        bounds = {
            "u_min": _bound(u_min, m, -float("inf"), "u_min"),
            "u_max": _bound(u_max, m, float("inf"), "u_max"),
            "x_min": _bound(x_min, n, -float("inf"), "x_min"),
            "x_max": _bound(x_max, n, float("inf"), "x_max"),
        }
        for lo, hi in (("u_min", "u_max"), ("x_min", "x_max")):
            # a lower bound of +inf (or an upper bound of −inf) leaves no feasible point at all;
            # it is not "no bound" (that is −inf / +inf, or None)
            for name, t, sign in ((lo, bounds[lo], "+inf"), (hi, bounds[hi], "-inf")):
                empty = (t == (float("inf") if sign == "+inf" else -float("inf"))).nonzero().flatten().tolist()
                if empty:
                    raise InvalidInputError(
                        f"{name} is {sign} for channel(s) {empty}: no value satisfies that bound, so the problem "
                        f"has no feasible point; for a channel without a bound pass {'-inf' if sign == '+inf' else '+inf'}"
                        f" (or leave {name} out)"
                    )
            bad = (bounds[lo] > bounds[hi]).nonzero().flatten().tolist()
            if bad:
                raise InvalidInputError(
                    f"{lo} > {hi} for channel(s) {bad}: {bounds[lo][bad].tolist()} > {bounds[hi][bad].tolist()}"
                )
        return cls(A_, B_, Q_, R_, horizon, Qf_, C_, E_, **bounds)

    # -- sizes ------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """State size."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Control size."""
        return self.B.shape[1]

    @property
    def q(self) -> int:
        """Reference (tracked output) size."""
        return self.C.shape[0]

    @property
    def has_control_bounds(self) -> bool:
        return bool(torch.isfinite(self.u_min).any() or torch.isfinite(self.u_max).any())

    @property
    def has_state_bounds(self) -> bool:
        return bool(torch.isfinite(self.x_min).any() or torch.isfinite(self.x_max).any())

    @property
    def has_bounds(self) -> bool:
        return self.has_control_bounds or self.has_state_bounds

    def kwargs(self) -> dict[str, Any]:
        """The fields as keyword arguments of :meth:`create` (and of every controller)."""
        return {k: getattr(self, k) for k in FIELDS}

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> "MPCProblem":
        """A copy with every tensor moved to ``dtype``/``device``."""
        fields = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k, v in fields.items():
            if isinstance(v, Tensor):
                fields[k] = v.to(dtype=dtype, device=device)
        return MPCProblem(**fields)

    # -- checks -----------------------------------------------------------------------
    def check_inputs(self, x0: Tensor, reference: Tensor, reference_name: str = "reference") -> None:
        """Raise a clear error for wrong shapes or non-finite values in x0 or the reference."""
        for t, name in ((x0, "x0"), (reference, reference_name)):
            if not isinstance(t, Tensor):
                raise InvalidInputError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
            if t.is_complex():
                raise InvalidInputError(f"{name} is complex ({t.dtype}); pass a real floating-point tensor")
        if x0.ndim != 2 or x0.shape[1] != self.n:
            raise ShapeError(f"x0 must be [N, n] = [N, {self.n}], got {list(x0.shape)}")
        F, q = self.horizon, self.q
        if reference.ndim != 3 or reference.shape[1:] != (F, q):
            raise ShapeError(
                f"{reference_name} must be [N, F, q] = [N, {F}, {q}] (horizon={F}, q = rows of C), "
                f"got {list(reference.shape)}"
            )
        if reference.shape[0] != x0.shape[0]:
            raise ShapeError(f"x0 has {x0.shape[0]} rows but {reference_name} has {reference.shape[0]}")
        for t, name in ((x0, "x0"), (reference, reference_name)):
            if all_finite(t):  # the common case: one sum
                continue
            bad = (~torch.isfinite(t)).flatten(1).any(dim=1).nonzero().flatten()
            if bad.numel():
                raise InvalidInputError(
                    f"{name} contains NaN or inf in batch row(s) {_rows(bad)}; clean or drop those rows"
                )

    def check_x0_in_box(self, x0: Tensor) -> None:
        """Raise :class:`InvalidInputError` for rows whose x0 ``[N, n]`` lies outside [x_min, x_max].

        The bounds bind at t = 1..F only, but a start outside the box makes hard bounds
        infeasible or the plan meaningless; controllers with soft state bounds skip this.
        """
        box = self._x0_box(x0)
        if box is None:
            return
        out = (x0 < box[0]) | (x0 > box[1])
        if bool(out.any()):
            bad = out.any(dim=1).nonzero().flatten()
            channels = out.any(dim=0).nonzero().flatten().tolist()
            raise InvalidInputError(
                f"x0 lies outside the state box [x_min, x_max] in batch row(s) {_rows(bad)} (channel(s) "
                f"{channels}); move x0 inside, widen x_min/x_max, or soften the state bounds "
                f"(soft_state_bounds=True)"
            )

    def _x0_box(self, like: Tensor) -> tuple[Tensor, Tensor] | None:
        """``(x_min − slack, x_max + slack)`` in ``like``'s dtype and device, with slack
        ``1e-9·(1 + max(|x_min|, |x_max|))`` (finite bounds), or None without state bounds; built
        once (:meth:`derived`): it is checked on every controller call, and rebuilding it was
        most of the check."""
        def build() -> tuple[Tensor, Tensor] | None:
            if not self.has_state_bounds:
                return None
            lo, hi = self.x_min.to(like), self.x_max.to(like)
            slack = 1e-9 * (1 + torch.maximum(lo.abs().nan_to_num(posinf=0.0), hi.abs().nan_to_num(posinf=0.0)))
            return lo - slack, hi + slack

        return self.derived("x0_box", (self.x_min, self.x_max), like.dtype, like.device, build)

    def derived(self, name: str, fields: Sequence[Tensor], dtype: torch.dtype, device: torch.device | str,
                build: Callable[[], Any], extra: tuple = ()) -> Any:
        """``build()``, kept on the problem under ``name`` per dtype, device, ``extra`` and the
        versions of the tensors ``fields`` it is made from, so an in-place edit of one of them
        builds it again. For what the hot path derives from the problem's matrices (at most a
        handful of dtypes × devices are kept per name)."""
        key = (dtype, str(device), extra, tuple((M.data_ptr(), M._version) for M in fields))
        cache = self.__dict__.setdefault("_derived_cache", {}).setdefault(name, {})
        if key not in cache:
            if len(cache) > 8:
                cache.clear()
            cache[key] = build()
        return cache[key]

    # -- the cost ---------------------------------------------------------------------
    def rollout(self, x0: Tensor, u: Tensor, exogenous: Tensor | None = None) -> Tensor:
        """States ``[N, T+1, n]`` reached from x0 ``[N, n]`` with controls u ``[N, T, m]``.

        ``exogenous`` ``[N, T, q]`` enters through E (``exogenous[:, t]`` is r_{t+1}). The plain
        loop over time steps: with :meth:`cost`, the reference that the condensed
        :meth:`control_cost` is tested against.
        """
        A, B, E = (M.to(u) for M in (self.A, self.B, self.E))
        xs = [x0]
        x = x0
        for t in range(u.shape[1]):
            x = x @ A.T + u[:, t] @ B.T
            if exogenous is not None:
                x = x + exogenous[:, t] @ E.T
            xs.append(x)
        return torch.stack(xs, dim=1)

    def cost(self, x: Tensor, u: Tensor, reference: Tensor) -> Tensor:
        """Per-sample tracking cost ``[N]`` of states ``[N, F+1, n]`` and controls ``[N, F, m]``.

        ``cost(rollout(x0, u, future), u, future)`` is J^C step by step: the reference that the
        condensed :meth:`control_cost` is tested against.
        """
        C, Q, Qf, R = (M.to(u) for M in (self.C, self.Q, self.Qf, self.R))
        err = x[:, 1:] @ C.T - reference  # [N, F, q]; err[:, t-1] = C x_t − r_t
        stage = torch.einsum("nti,ij,ntj->n", err[:, :-1], Q, err[:, :-1])
        terminal = torch.einsum("ni,ij,nj->n", err[:, -1], Qf, err[:, -1])
        effort = torch.einsum("nti,ij,ntj->n", u, R, u)
        return stage + terminal + effort

    def control_cost(self, u: Tensor, x0: Tensor, future: Tensor) -> Tensor:
        """J^C(u; x0, s_F) ``[N]``: the plan u ``[N, F, m]`` rolled out from x0 ``[N, n]`` (the true
        future ``[N, F, q]`` as exogenous input), scored on stage + terminal tracking of the true
        future plus control effort.

        The numbers of ``cost(rollout(x0, u, future), u, future)``, computed in condensed form:
        the tracking errors of all steps are linear in (x0, u, s_F), so they are three matrix
        products with matrices built once per problem (:meth:`_cost_matrices`), and the weights
        are one more (or an elementwise product where Q, Qf and R are diagonal). It is the game's
        inner-loop cost, evaluated on every pass of 𝒥; the loop's 2F small products and their
        backward dominated 𝒥 outside the controller. Sums run in another order, so float32 values
        differ from the loop's at rounding level (tests/test_costs.py bounds the difference).
        """
        mats = self._cost_matrices(u.dtype, u.device)
        N = u.shape[0]
        u_flat, r_flat = u.reshape(N, -1), future.reshape(N, -1)
        err = x0 @ mats.from_x0 + u_flat @ mats.from_u  # [N, F·q]: C x_t − r_t, t = 1..F, step-major
        err = err - r_flat if mats.from_r is None else err + r_flat @ mats.from_r
        return _quadratic(err, mats.track) + _quadratic(u_flat, mats.effort)

    def _cost_matrices(self, dtype: torch.dtype, device: torch.device | str) -> _CostMatrices:
        """:class:`_CostMatrices` of this problem, built in float64 once and kept on the problem
        (:meth:`derived`: an in-place edit of a matrix rebuilds it)."""
        fields = (self.A, self.B, self.C, self.E, self.Q, self.Qf, self.R)

        def build() -> _CostMatrices:
            A, B, C, E, Q, Qf, R = (M.detach().to(torch.float64) for M in fields)
            F = self.horizon
            Phi, Gamma, Psi = prediction_matrices(A, B, E, F)  # x = Φ x0 + Γ U + Ψ Rf, [F·n, ·]
            Cb = torch.block_diag(*[C] * F)  # [F·q, F·n]
            track = torch.block_diag(*([Q] * (F - 1) + [Qf]))
            effort = torch.block_diag(*[R] * F)

            def weights(W: Tensor) -> Tensor:
                return torch.diagonal(W).clone() if torch.equal(W, torch.diag(torch.diagonal(W))) else W

            from_r = None if not bool(E.any()) else (Cb @ Psi - torch.eye(Cb.shape[0], dtype=torch.float64)).T
            mats = _CostMatrices((Cb @ Phi).T, (Cb @ Gamma).T, from_r, weights(track), weights(effort))
            return _CostMatrices(*(None if M is None else M.to(dtype=dtype, device=device).contiguous()
                                   for M in (getattr(mats, f.name) for f in dataclasses.fields(mats))))

        return self.derived("cost_matrices", fields, dtype, device, build, extra=(self.horizon,))


@dataclass(frozen=True)
class _CostMatrices:
    """The matrices of :meth:`MPCProblem.control_cost` for one problem, dtype and device
    (row-vector form).

    ``err = x0 @ from_x0 + U @ from_u + Rf @ from_r`` ``[N, F·q]`` (``from_r = None``: E = 0, so
    ``err = ... − Rf``); ``track [F·q, F·q]`` = blockdiag(Q, .., Q, Qf), ``effort [F·m, F·m]`` =
    blockdiag(R, .., R), each stored as its diagonal ``[F·q]`` / ``[F·m]`` where it is diagonal.
    """

    from_x0: Tensor  # [n, F·q]
    from_u: Tensor  # [F·m, F·q]
    from_r: Tensor | None  # [F·q, F·q]
    track: Tensor
    effort: Tensor


def _quadratic(v: Tensor, W: Tensor) -> Tensor:
    """Per-row vᵀ W v ``[N]`` for v ``[N, d]``; W ``[d, d]``, or its diagonal ``[d]``."""
    return (v * v * W).sum(1) if W.ndim == 1 else ((v @ W) * v).sum(1)


def prediction_matrices(A: Tensor, B: Tensor, E: Tensor, F: int) -> tuple[Tensor, Tensor, Tensor]:
    """``(Φ [F·n, n], Γ [F·n, F·m], Ψ [F·n, F·q])`` with ``[x_1; ..; x_F] = Φ x0 + Γ U + Ψ Rf`` for
    ``x_{t+1} = A x_t + B u_t + E r_{t+1}``."""
    n, m, q = A.shape[0], B.shape[1], E.shape[1]
    powers = [torch.eye(n, dtype=A.dtype, device=A.device)]
    for _ in range(F):
        powers.append(A @ powers[-1])
    Phi = torch.cat(powers[1:], 0)
    Gamma = A.new_zeros(F * n, F * m)
    Psi = A.new_zeros(F * n, F * q)
    for t in range(1, F + 1):  # block row of x_t
        for k in range(t):  # u_k and r_{k+1} act on x_{k+1}, then A^{t-1-k}
            Gamma[(t - 1) * n : t * n, k * m : (k + 1) * m] = powers[t - 1 - k] @ B
            Psi[(t - 1) * n : t * n, k * q : (k + 1) * q] = powers[t - 1 - k] @ E
    return Phi, Gamma, Psi


def _rows(idx: Tensor, limit: int = 10) -> str:
    rows = idx.tolist()
    text = ", ".join(str(r) for r in rows[:limit])
    return text + (f", ... ({len(rows)} rows)" if len(rows) > limit else "")
