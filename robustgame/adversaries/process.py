"""A process-level adversary: per-sample ascent over the innovations of history and future together.

The threat model of design §6 perturbs the *observed* history inside a box. The process-level
threat model of design §7.4 perturbs the data-generating process instead, for datasets with a
differentiable generator (ARIMA, :mod:`robustgame.datasets.arima_torch`): window i's
innovations w_i ``[D]`` (D = H + F − 1) move by δw_i = σ z_i, with σ the training
distribution's innovation std, so the history the forecaster sees *and* the future it is
scored on move together, by M_i δw_i. The budget on z (``ProcessBudget``) is

* ``box``: |z_t| ≤ r at every step (|δw_t| ≤ r σ);
* ``l2``: ‖z‖₂ ≤ r √D (‖δw‖₂ ≤ r σ √D: a root-mean-square change of r σ per innovation), the
  per-window form of a Wasserstein-2 ball around the nominal noise. In distributionally
  robust LQG the worst case in a Wasserstein ball around Gaussian noise is Gaussian noise with
  an inflated covariance (Taskesen, Iancu, Koçyiğit & Kuhn, NeurIPS 2023); the ARIMA OoD set
  is exactly such an inflation (σ five times larger), which a history-only box cannot model.

The cost maximised is the reported per-sample cost of design §4.5 at the perturbed window,
``regret + λf‖(s_F' − ŝ_F)/σ_F‖²`` with ŝ_F forecast from the perturbed history and the regret
against the plan made on the perturbed future s_F' (:class:`ProcessCost`). The plan made on
the truth is solved without a graph and its cost differentiated at that plan: the envelope
theorem gives the exact derivative of the optimal cost J^C(u*(s_F'); s_F') where the future
does not enter the controller's constraints or dynamics (E = 0, as in the ARIMA problem;
otherwise the solve is differentiated).

:func:`maximize_innovations` is projected ascent (sign steps in the box, normalised-gradient
steps in the ℓ2 ball) from the two constant points ±r and ``restarts`` random starts, all
ascending together as one stacked batch, with a per-sample step that halves where a step would
lower the cost (the step is undone) and grows back otherwise; z = 0 is a candidate too, so the
attack never scores below no attack.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor

from robustgame import keys
from robustgame.adversaries.per_sample import PerSampleAdversary
from robustgame.costs import GameCost, control_cost
from robustgame.datasets.arima_torch import perturbed_windows
from robustgame.errors import ConfigError, InvalidInputError, SolverFailedError

__all__ = ["PROCESS_BUDGETS", "check_budget", "ProcessBudget", "maximize_innovations", "ProcessCost", "ProcessAttack"]

#: The budgets of the process-level threat model (module docstring).
PROCESS_BUDGETS: tuple[str, ...] = ("box", "l2")


def check_budget(section: str, budget: str) -> None:
    """Refuse a configuration section whose ``budget`` is not one of :data:`PROCESS_BUDGETS`."""
    if budget not in PROCESS_BUDGETS:
        raise ConfigError(f"{section}.budget: unknown budget {budget!r}; budgets: {list(PROCESS_BUDGETS)}")


@dataclass(frozen=True)
class ProcessBudget:
    """The set z may range over, in units of the innovations' std σ (module docstring).

    Attributes:
        kind: ``box`` (|z_t| ≤ radius) or ``l2`` (‖z‖₂ ≤ radius·√D).
        radius: r > 0.
    """

    kind: str
    radius: float

    def __post_init__(self) -> None:
        if self.kind not in PROCESS_BUDGETS:
            raise InvalidInputError(f"budget must be one of {PROCESS_BUDGETS}, got {self.kind!r}")
        if not (isinstance(self.radius, (int, float)) and math.isfinite(self.radius) and self.radius > 0):
            raise InvalidInputError(f"the budget's radius must be a number > 0, got {self.radius!r}")

    def project(self, z: Tensor) -> Tensor:
        """The nearest point of the budget to each row of ``z`` ``[M, D]``."""
        if self.kind == "box":
            return z.clamp(-self.radius, self.radius)
        cap = self.radius * math.sqrt(z.shape[-1])
        norm = z.norm(dim=-1, keepdim=True)
        return z * torch.where(norm > cap, cap / norm.clamp_min(torch.finfo(z.dtype).tiny), torch.ones_like(norm))

    def direction(self, g: Tensor) -> Tensor:
        """The steepest-ascent direction of the budget's norm, scaled to unit RMS per coordinate:
        sign(g) (box) or g √D / ‖g‖₂ (ℓ2)."""
        if self.kind == "box":
            return g.sign()
        norm = g.norm(dim=-1, keepdim=True)
        d = g * math.sqrt(g.shape[-1]) / norm.clamp_min(torch.finfo(g.dtype).tiny)
        return torch.where(norm > 0, d, torch.zeros_like(g))

    def random(self, shape: tuple[int, int], generator: torch.Generator, like: Tensor) -> Tensor:
        """Points drawn uniformly in the budget ``[M, D]`` (seeded by ``generator``)."""
        if self.kind == "box":
            u = torch.rand(shape, generator=generator, dtype=torch.float64)
            return ((2 * u - 1) * self.radius).to(like)
        g = torch.randn(shape, generator=generator, dtype=torch.float64)
        r = torch.rand(shape[:1], generator=generator, dtype=torch.float64).pow(1.0 / shape[1])
        z = g / g.norm(dim=-1, keepdim=True) * (self.radius * math.sqrt(shape[1])) * r[:, None]
        return z.to(like)

    def size(self, z: Tensor) -> Tensor:
        """Each row's size in the budget's own units ``[M]`` (≤ radius inside it): max |z_t|, or
        the RMS ‖z‖₂/√D."""
        if self.kind == "box":
            return z.abs().amax(dim=-1)
        return z.norm(dim=-1) / math.sqrt(z.shape[-1])


#: ``z [R·N, D] -> cost [R·N]``: row r·N + i is copy r of sample i; row i depends on row i only
ProcessObjective = Callable[[Tensor], Tensor]


def _finite(v: Tensor) -> Tensor:
    return torch.where(torch.isfinite(v), v, torch.full_like(v, -torch.inf))


def maximize_innovations(objective: ProcessObjective, n: int, dim: int, budget: ProcessBudget, *, steps: int,
                         restarts: int, step_size: float | None, generator: torch.Generator,
                         dtype: torch.dtype = torch.float64, device: str | torch.device = "cpu"
                         ) -> tuple[Tensor, Tensor]:
    """Per-sample projected ascent of ``objective`` over z ``[n, dim]`` in ``budget`` (module doc).

    Args:
        objective: the per-sample cost of z, also of R stacked copies of the batch.
        steps: ascent steps per start (≥ 1).
        restarts: random starts, besides the two constant ones (≥ 0).
        step_size: α in units of σ per coordinate (``None``: 2.5·radius/steps in the box,
            the radius in the ℓ2 ball, where a step along the sphere must be long to turn
            towards the top direction in a few steps).
        generator: draws the random starts (its sequence continues across calls).

    Returns:
        ``(z [n, dim], value [n])``: each sample's best point found (z = 0 included) and its cost.
    """
    if steps < 1 or restarts < 0:
        raise InvalidInputError(f"steps must be ≥ 1 and restarts ≥ 0, got {steps} and {restarts}")
    with torch.enable_grad():
        zeros = torch.zeros(n, dim, dtype=dtype, device=device)
        with torch.no_grad():
            best_v = _finite(objective(zeros).detach())
        best_z = zeros.clone()
        if n == 0:
            return best_z, best_v
        const = torch.full((n, dim), budget.radius, dtype=dtype, device=device)
        starts = [const, -const] + [budget.random((n, dim), generator, zeros) for _ in range(restarts)]
        reps = len(starts)
        z = torch.cat(starts)
        if step_size is not None:
            alpha = float(step_size)
        elif budget.kind == "box":
            alpha = 2.5 * budget.radius / steps  # sign steps, as PGD's (Madry et al.)
        else:  # a step of the ball's radius: on the sphere, close to power iteration on a quadratic
            alpha = budget.radius
        v, g = PerSampleAdversary.value_and_grad(objective, z)
        v = _finite(v)
        run_z, run_v = z, v
        scale = torch.ones(z.shape[0], 1, dtype=dtype, device=device)
        for k in range(steps):
            z_new = budget.project(z + scale * alpha * budget.direction(g))
            if k < steps - 1:
                v_new, g_new = PerSampleAdversary.value_and_grad(objective, z_new)
            else:
                with torch.no_grad():
                    v_new, g_new = objective(z_new).detach(), g
            v_new = _finite(v_new)
            better = v_new > run_v
            run_z = torch.where(better[:, None], z_new, run_z)
            run_v = torch.where(better, v_new, run_v)
            keep = v_new >= v
            z, v = torch.where(keep[:, None], z_new, z), torch.where(keep, v_new, v)
            g = torch.where(keep[:, None], g_new, g)
            scale = torch.where(keep[:, None], (1.2 * scale).clamp(max=1.0), 0.5 * scale)
        for r in range(reps):  # in order: a tie keeps the earlier start
            rz, rv = run_z[r * n:(r + 1) * n], run_v[r * n:(r + 1) * n]
            better = rv > best_v
            best_z = torch.where(better[:, None], rz, best_z)
            best_v = torch.where(better, rv, best_v)
    bad = (~torch.isfinite(best_v)).nonzero().flatten()
    if bad.numel():
        raise SolverFailedError(f"process attack: the cost is not finite anywhere it looked for rows {bad[:10].tolist()}")
    return best_z.detach(), best_v


class ProcessCost:
    """The reported per-sample cost of a forecaster on windows whose innovations moved by σ z.

    Args:
        game: 𝒥 of the forecaster (its adversary is not used): the forecaster, controller, λf
            and scales of the reported cost.
        td: the windows ``[N]`` (``history`` ``[N, H, 1]``, ``future`` ``[N, F, 1]``, ``x0``).
        response: their impulse responses M ``[N, H + F, H + F − 1]``
            (:func:`~robustgame.datasets.arima_torch.innovation_response`).
        sigma: σ, the unit of z (the training distribution's innovation std).
    """

    def __init__(self, game: GameCost, td: TensorDictBase, response: Tensor, sigma: float) -> None:
        self.game = game.with_adversary(None)
        self.td = td.select(keys.HISTORY, keys.FUTURE, keys.X0)
        self.response = response
        self.sigma = float(sigma)
        self.n = td.batch_size[0]
        problem = getattr(game.controller, "problem", None)
        E = getattr(problem, "E", None)
        #: whether the truth's plan cost may be differentiated at the plan (the envelope theorem)
        self.envelope = E is not None and bool((E == 0).all())
        self._copies: dict[int, tuple[TensorDictBase, Tensor]] = {}

    @property
    def dim(self) -> int:
        return self.response.shape[-1]

    def windows(self, z: Tensor, reps: int = 1) -> TensorDictBase:
        """The windows (R stacked copies of the batch, with ``reps``) with innovations moved by
        σ z ``[R·N, D]``: ``history``, ``future`` and ``x0``; differentiable in z."""
        if reps not in self._copies:
            td = self.td if reps == 1 else torch.cat([self.td] * reps, 0)
            self._copies[reps] = (td, self.response if reps == 1 else self.response.repeat(reps, 1, 1))
        td, response = self._copies[reps]
        h = td.get(keys.HISTORY)
        hist, fut = perturbed_windows(h, td.get(keys.FUTURE), response, self.sigma * z.to(response))
        out = td.clone(recurse=False)
        out.set(keys.HISTORY, hist.to(h.dtype))
        out.set(keys.FUTURE, fut.to(h.dtype))
        return out

    def costs(self, z: Tensor) -> Tensor:
        """The reported per-sample cost ``[R·N]`` at z ``[R·N, D]``, differentiable in z (and in
        the forecaster's parameters)."""
        reps = z.shape[0] // self.n if self.n else 1
        td = self.windows(z, reps)
        x0, future = td.get(keys.X0), td.get(keys.FUTURE)
        controller = self.game.controller
        if self.envelope:
            with torch.no_grad():
                _, u_true = controller.solve(x0, future.detach())
            cost_true = control_cost(controller, u_true.detach(), x0, future)
        else:
            _, u_true = controller.solve(x0, future)
            cost_true = control_cost(controller, u_true, x0, future)
        terms = self.game.terms(td, td.get(keys.HISTORY), cost_true)
        return terms["regret"] + terms["forecast_penalty"]


class ProcessAttack:
    """A fresh per-sample process-level attack (:func:`maximize_innovations` on :class:`ProcessCost`).

    Args:
        budget: where z ranges.
        steps, restarts, step_size: of the ascent.
        seed: seeds the random starts (the generator's sequence continues across calls and is
            part of a trainer's checkpoint, :attr:`generator`).
    """

    def __init__(self, budget: ProcessBudget, steps: int, restarts: int, step_size: float | None = None,
                 seed: int = 0) -> None:
        self.budget, self.steps, self.restarts, self.step_size = budget, int(steps), int(restarts), step_size
        self.generator = torch.Generator().manual_seed(int(seed))

    def maximize(self, cost: ProcessCost) -> tuple[Tensor, Tensor]:
        """``(z* [N, D], cost at z* [N])`` for the windows of ``cost``."""
        like = cost.response
        return maximize_innovations(cost.costs, cost.n, cost.dim, self.budget, steps=self.steps,
                                    restarts=self.restarts, step_size=self.step_size, generator=self.generator,
                                    dtype=like.dtype, device=like.device)

    def attacked(self, cost: ProcessCost) -> tuple[TensorDict, Tensor]:
        """The windows at z* (detached: ``history``, ``future``, ``x0``) and z* ``[N, D]``."""
        z, _ = self.maximize(cost)
        with torch.no_grad():
            td = cost.windows(z)
        return td.apply(lambda t: t.detach()), z
