"""``pgd``: per-sample projected gradient ascent on 𝒥 inside the box (Madry et al., ICLR 2018)."""

from __future__ import annotations

import operator
from typing import Sequence

import torch
from torch import Tensor

from robustgame.adversaries.base import Stats
from robustgame.adversaries.per_sample import Objective, PerSampleAdversary
from robustgame.errors import InvalidInputError, ShapeError
from robustgame.registry import register

__all__ = ["PGDAdversary"]

NORMS = ("sign", "l2")


@register("adversary", "pgd")
class PGDAdversary(PerSampleAdversary):
    """K projected ascent steps on each sample's 𝒥 in normalised units z = δ/σ_H, box |z| ≤ b.

    Per restart, from z⁰ (uniform in the box with ``random_start``, else 0)::

        g = ∂𝒥_i/∂z_i                                   (one backward of Σ_i 𝒥_i)
        z ← clip(z + α ⊙ d(g), −b, b)                     d = sign(g)          (norm="sign", L∞ steepest ascent)
                                                          d = g / rms_i(g)     (norm="l2": the same Euclidean length)

    With ``adaptive`` (default) each coordinate's step halves where its gradient changes sign
    and grows by 1.2, up to α, where it keeps it (as in Rprop), and a step that lowers a sample's 𝒥 is undone and that sample's steps
    halved: the ascent is monotone and settles on interior maximisers, where fixed sign steps
    oscillate by α, while a vertex maximiser (no sign change) is reached at full speed.
    Without it (Madry's fixed steps) the best iterate seen is kept. Over restarts each sample
    keeps its best point, and δ = 0 is always a candidate, so the result never scores below no
    attack. A call costs ``restarts · (steps + 1)`` evaluations of 𝒥 (one more with random
    starts, at δ = 0), ``restarts · steps`` of them with a backward pass.

    Args:
        bound: b (required), in normalised units, a scalar or one per attacked channel.
        steps: K ≥ 1 (default 7).
        step_size: α in normalised units, scalar or one per attacked channel (default 2.5·b/K).
        restarts: independent starts (default 1); the first is from 0 if ``random_start`` is False.
        random_start: start uniformly in the box (default True).
        norm: ``"sign"`` (default) or ``"l2"``.
        adaptive: step control as described above (default True).
        seed: seeds the generator of the random starts (the sequence continues across calls).
        history_len, in_channels, channel_mask, history_mean, history_std, in_keys, out_keys:
            see :class:`~robustgame.adversaries.base.AdversaryBase`.

    Example::

        >>> pgd = make("adversary", "pgd", history_len=25, in_channels=1, bound=0.3, steps=10)
        >>> game = GameCost(forecaster, pgd, controller, lambda_f=2.0, lambda_a=2.0)
        >>> game(batch)["loss_game"].backward()      # the forecaster's gradient at δ*
    """

    def __init__(
        self, history_len: int, in_channels: int, channel_mask=None, bound=None, steps: int = 7,
        step_size: float | Sequence[float] | None = None, restarts: int = 1, random_start: bool = True,
        norm: str = "sign", adaptive: bool = True, seed: int = 0, *, history_mean: Stats = None,
        history_std: Stats = None, in_keys=None, out_keys=None,
    ) -> None:
        super().__init__(history_len, in_channels, channel_mask, bound, history_mean=history_mean,
                         history_std=history_std, in_keys=in_keys, out_keys=out_keys)
        for name, value in (("steps", steps), ("restarts", restarts)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise InvalidInputError(f"{name} must be a positive integer, got {value!r}")
        if norm not in NORMS:
            raise InvalidInputError(f"norm must be one of {NORMS}, got {norm!r}")
        try:
            if isinstance(seed, bool):
                raise TypeError
            seed = operator.index(seed)  # numpy integers too
        except TypeError:
            raise InvalidInputError(f"seed must be an integer, got {seed!r}") from None
        if seed < 0:
            raise InvalidInputError(f"seed must be an integer ≥ 0, got {seed!r}")
        self.steps, self.restarts, self.norm = steps, restarts, norm
        self.random_start, self.adaptive, self.seed = bool(random_start), bool(adaptive), seed
        if step_size is None:
            alpha = 2.5 * self.bound / steps
        else:
            alpha = torch.as_tensor(step_size, dtype=torch.float32).detach().clone().reshape(-1)
            if alpha.numel() == 1:
                alpha = alpha.expand(self.num_attacked).clone()
            if alpha.numel() != self.num_attacked:
                raise ShapeError(f"step_size must be a scalar or have one entry per attacked channel "
                                 f"({self.num_attacked}), got {alpha.numel()}")
            if not (torch.isfinite(alpha).all() and (alpha > 0).all()):
                raise InvalidInputError(f"step_size must be finite and > 0, got {alpha.tolist()}")
        self.register_buffer("step_size", alpha)
        self.generator = torch.Generator(device="cpu").manual_seed(seed)

    def _start(self, zeros: Tensor, b: Tensor, random: bool) -> Tensor:
        if not random:
            return zeros.clone()
        u = torch.rand(zeros.shape, generator=self.generator, dtype=torch.float64)
        return ((2.0 * u - 1.0).to(zeros) * b)

    def _direction(self, g: Tensor) -> Tensor:
        if self.norm == "sign":
            return g.sign()
        rms = g.pow(2).mean(dim=(1, 2), keepdim=True).sqrt()
        return torch.where(rms > 0, g / rms.clamp_min(torch.finfo(g.dtype).tiny), torch.zeros_like(g))

    def _maximize(self, objective: Objective, zeros: Tensor, rows: Tensor, stacked: bool = False) -> Tensor:
        b = self.box(zeros)
        alpha = self.step_size.to(zeros)
        live = rows.reshape(-1, 1, 1).to(zeros)  # 0 on rows that stay clean: their z never moves
        n = zeros.shape[0]
        best_z, best_v = zeros.clone(), torch.full(zeros.shape[:1], -torch.inf, dtype=zeros.dtype,
                                                   device=zeros.device)
        if self.random_start:  # δ = 0 is a candidate too: the attack never scores below no attack
            with torch.no_grad():
                v0 = objective(zeros).detach()
            best_v = torch.where(torch.isfinite(v0), v0, best_v)
        # With a cost that takes stacked copies of the batch, all restarts ascend together in one
        # [R·N] batch: every step is per row, so each restart follows the same path as alone.
        together = stacked and self.restarts > 1
        groups = [range(self.restarts)] if together else [range(r, r + 1) for r in range(self.restarts)]
        for group in groups:
            starts = [self._start(zeros, b, self.random_start or r > 0) * live for r in group]  # drawn in order
            R = len(starts)
            run_z, run_v = self._ascend(objective, starts[0] if R == 1 else torch.cat(starts), b, alpha,
                                        live if R == 1 else live.repeat(R, 1, 1))
            for i in range(R):  # restarts in order, as one after another would keep them
                rz, rv = run_z[i * n:(i + 1) * n], run_v[i * n:(i + 1) * n]
                better = rv > best_v
                best_z = torch.where(better.reshape(-1, 1, 1), rz, best_z)
                best_v = torch.where(better, rv, best_v)
        return self._best_found("pgd", best_z, best_v, rows, live)

    def _ascend(self, objective: Objective, z: Tensor, b: Tensor, alpha: Tensor, live: Tensor
                ) -> tuple[Tensor, Tensor]:
        """One restart's ascent from z ``[M, H, k]``: its best iterate and value ``[M]``."""
        v, g = self.value_and_grad(objective, z)
        v = torch.where(torch.isfinite(v), v, -torch.inf)
        scale = torch.ones_like(z)  # per-coordinate step multiplier (adaptive)
        run_z, run_v = z, v  # the best iterate of this restart (z itself when adaptive)
        for k in range(self.steps):
            z_new = torch.clamp(z + scale * alpha * self._direction(g) * live, -b, b)
            if k < self.steps - 1:
                v_new, g_new = self.value_and_grad(objective, z_new)
            else:  # the last point needs no gradient
                with torch.no_grad():
                    v_new, g_new = objective(z_new).detach(), g
            v_new = torch.where(torch.isfinite(v_new), v_new, -torch.inf)  # a failed point is never taken
            better = v_new > run_v
            run_z = torch.where(better.reshape(-1, 1, 1), z_new, run_z)
            run_v = torch.where(better, v_new, run_v)
            if self.adaptive:
                keep = (v_new >= v).reshape(-1, 1, 1)
                flipped = (g_new * g) < 0
                grown = torch.clamp(1.2 * scale, max=1.0)
                scale = torch.where(keep & ~flipped, grown, 0.5 * scale)
                z, v = torch.where(keep, z_new, z), torch.where(keep.flatten(), v_new, v)
                g = torch.where(keep, g_new, g)
            else:
                z, v, g = z_new, v_new, g_new
        return run_z, run_v

    def extra_repr(self) -> str:
        return (f"{super().extra_repr()}, steps={self.steps}, step_size={self.step_size.tolist()}, "
                f"restarts={self.restarts}, random_start={self.random_start}, norm={self.norm!r}, "
                f"adaptive={self.adaptive}, seed={self.seed}")
