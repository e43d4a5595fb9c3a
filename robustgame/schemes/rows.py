"""The training rows the built-in schemes share: the original set, and the ``schemes.n_added``
rows that Random copies with noise and the robust schemes hand to their adversary."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.seeding import seed_for

if TYPE_CHECKING:
    from robustgame.context import ExperimentView

__all__ = ["original_rows", "n_added", "added_rows", "run_added_rows", "with_adv_mask"]


def original_rows(exp: "ExperimentView") -> TensorDict:
    """The original training set ``[n_train]``: histories, futures and initial states."""
    return exp.data.splits["train"].select(keys.HISTORY, keys.FUTURE, keys.X0)


def n_added(exp: "ExperimentView") -> int:
    """``schemes.n_added``, or the number of training rows where it is ``None``."""
    n = exp.cfg.schemes.n_added
    return exp.data.splits["train"].batch_size[0] if n is None else n


def added_rows(n_train: int, n_added: int, seed: int) -> torch.Tensor:
    """Indices ``[n_added]`` of the training rows that Random copies with noise and the robust
    schemes hand to their adversary: a seeded permutation, repeated if ``n_added > n_train``."""
    g = torch.Generator().manual_seed(seed)
    reps = math.ceil(n_added / n_train)
    return torch.cat([torch.randperm(n_train, generator=g) for _ in range(reps)])[:n_added]


#: The label of the seed of the added rows (Random and the robust schemes draw the same rows).
ADDED_ROWS_SEED = "added-rows"


def run_added_rows(exp: "ExperimentView") -> torch.Tensor:
    """:func:`added_rows` for this run: ``n_added`` rows drawn with the run's seed."""
    return added_rows(exp.data.splits["train"].batch_size[0], n_added(exp), seed_for(exp.cfg.seed, ADDED_ROWS_SEED))


def with_adv_mask(td: TensorDict, n_original: int) -> TensorDict:
    """``td`` with ``adv_mask`` ``[N]`` set: False on the first ``n_original`` rows (they stay
    clean), True on the rest (the adversary's)."""
    mask = torch.zeros(td.batch_size[0], dtype=torch.bool, device=td.device)
    mask[n_original:] = True
    td.set(keys.ADV_MASK, mask)
    return td
