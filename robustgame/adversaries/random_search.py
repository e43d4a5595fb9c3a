"""``random_search``: a gradient-free per-sample search over the box's vertices.

The member of the ``attack`` ensemble that does not trust gradients (design §7.1): a forecaster
whose cost is flat in δ where PGD starts (quantised outputs, saturations, obfuscated gradients)
gives PGD nothing to follow, while a search that only compares values still climbs. In the style
of the Square attack for ℓ∞ boxes: it moves between vertices of the box and accepts a move only
where it raises the sample's cost.
"""

from __future__ import annotations

import operator

import torch
from torch import Tensor

from robustgame.adversaries.base import Stats
from robustgame.adversaries.per_sample import Objective, PerSampleAdversary
from robustgame.errors import InvalidInputError
from robustgame.registry import register

__all__ = ["RandomSearchAdversary"]

#: the share of the budget (after the first four queries) at which the block length halves
_HALVINGS = (0.1, 0.25, 0.5, 0.75)


@register("adversary", "random_search")
class RandomSearchAdversary(PerSampleAdversary):
    """Per-sample random search over the vertices z ∈ {−b, b}^{H×k} of the box (normalised units).

    Each call spends ``queries`` evaluations of the per-sample cost (forward passes only, no
    gradient), all samples at once:

    1. δ = 0, then the two constant vertices z = +b and z = −b (a persistent bias on every
       attacked value), then one vertex of random signs; the search continues from the best
       of the three vertices, and δ = 0 stays a candidate (the result never scores below no
       attack);
    2. every further query flips the signs of one block of consecutive time steps on one
       attacked channel (both drawn per sample) and keeps the flip where it raises that
       sample's cost. The block is ``p_init``·H steps long at first and halves at 10, 25, 50
       and 75 % of the remaining budget (at least one step), as the Square attack shrinks
       its squares.

    Args:
        bound: b (required), in normalised units, a scalar or one per attacked channel.
        queries: evaluations of the cost per call (≥ 1; default 100).
        p_init: the first block's share of the history (0 < p_init ≤ 1; default 0.5).
        seed: seeds the generator of the random vertices and blocks (the sequence continues
            across calls).
        history_len, in_channels, channel_mask, history_mean, history_std, in_keys, out_keys:
            see :class:`~robustgame.adversaries.base.AdversaryBase`.
    """

    def __init__(
        self, history_len: int, in_channels: int, channel_mask=None, bound=None, queries: int = 100,
        p_init: float = 0.5, seed: int = 0, *, history_mean: Stats = None, history_std: Stats = None,
        in_keys=None, out_keys=None,
    ) -> None:
        super().__init__(history_len, in_channels, channel_mask, bound, history_mean=history_mean,
                         history_std=history_std, in_keys=in_keys, out_keys=out_keys)
        if not isinstance(queries, int) or isinstance(queries, bool) or queries < 1:
            raise InvalidInputError(f"queries must be a positive integer, got {queries!r}")
        if isinstance(p_init, bool) or not isinstance(p_init, (int, float)) or not 0 < p_init <= 1:
            raise InvalidInputError(f"p_init must be a number in (0, 1], got {p_init!r}")
        try:
            if isinstance(seed, bool):
                raise TypeError
            seed = operator.index(seed)
        except TypeError:
            raise InvalidInputError(f"seed must be an integer, got {seed!r}") from None
        if seed < 0:
            raise InvalidInputError(f"seed must be an integer ≥ 0, got {seed!r}")
        self.queries, self.p_init, self.seed = queries, float(p_init), seed
        self.generator = torch.Generator(device="cpu").manual_seed(seed)

    def block_length(self, i: int, flips: int) -> int:
        """The block length of flip ``i`` of ``flips`` (the schedule of the class doc)."""
        share = self.p_init * 0.5 ** sum(i >= f * flips for f in _HALVINGS)
        return max(1, min(self.history_len, int(round(share * self.history_len))))

    def _maximize(self, objective: Objective, zeros: Tensor, rows: Tensor, stacked: bool = False) -> Tensor:
        b = self.box(zeros)
        live = rows.reshape(-1, 1, 1).to(zeros)
        n, H, k = zeros.shape
        g = self.generator

        def value(z: Tensor) -> Tensor:
            with torch.no_grad():
                v = objective(z * live).detach()
            return torch.where(torch.isfinite(v), v, torch.full_like(v, -torch.inf))

        def random_signs(shape) -> Tensor:
            return (torch.randint(0, 2, shape, generator=g) * 2 - 1).to(zeros)

        best_z, best_v = zeros.clone(), value(zeros)
        left = self.queries - 1
        cur_s, cur_v = None, None  # the current vertex's signs [N, H, k] and value
        for s in (torch.ones_like(zeros), -torch.ones_like(zeros), random_signs(zeros.shape)):
            if left <= 0:
                break
            v = value(s * b)
            left -= 1
            if cur_s is None:
                cur_s, cur_v = s, v
            else:
                better = v > cur_v
                cur_s = torch.where(better.reshape(-1, 1, 1), s, cur_s)
                cur_v = torch.where(better, v, cur_v)
        flips = max(left, 0)
        t_idx = torch.arange(H).reshape(1, H, 1)
        c_idx = torch.arange(k).reshape(1, 1, k)
        for i in range(flips):
            h = self.block_length(i, flips)
            t0 = torch.randint(0, H - h + 1, (n, 1, 1), generator=g)
            ch = torch.randint(0, k, (n, 1, 1), generator=g)
            block = ((t_idx >= t0) & (t_idx < t0 + h) & (c_idx == ch)).to(zeros.device)
            s = torch.where(block, -cur_s, cur_s)
            v = value(s * b)
            better = v > cur_v
            cur_s = torch.where(better.reshape(-1, 1, 1), s, cur_s)
            cur_v = torch.where(better, v, cur_v)
        if cur_s is not None:
            better = cur_v > best_v
            best_z = torch.where(better.reshape(-1, 1, 1), cur_s * b, best_z)
            best_v = torch.where(better, cur_v, best_v)
        return self._best_found("random_search", best_z, best_v, rows, live)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, queries={self.queries}, p_init={self.p_init}, seed={self.seed}"
