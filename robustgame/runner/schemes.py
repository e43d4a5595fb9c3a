"""The training sets of the schemes (SPEC §4 and §6).

Every scheme but Original and Oracle trains on the original set plus ``n_added`` more rows:
Data Added on fresh draws of the training distribution, Random on noisy copies of training
histories, ``robust`` and ``robust_pgd`` on copies of the *same* training rows, which their
adversary perturbs (flagged in ``adv_mask``), and ``robust_pgd_added`` on Data Added's fresh
draws, which its adversary perturbs (robustness and more data together). Oracle trains on a set
drawn from the shifted distribution (``schemes.oracle``), to measure how much headroom there is.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.errors import ConfigError
from robustgame.runner.build import Experiment, seed_for
from robustgame.runner.config import ROBUST_SCHEMES
from robustgame.runner.train import ADV_MASK

__all__ = ["added_rows", "scheme_training_set"]


def added_rows(n_train: int, n_added: int, seed: int) -> torch.Tensor:
    """Indices ``[n_added]`` of the training rows that Random copies with noise and the robust
    schemes hand to their adversary: a seeded permutation, repeated if ``n_added > n_train``."""
    g = torch.Generator().manual_seed(seed)
    reps = math.ceil(n_added / n_train)
    return torch.cat([torch.randperm(n_train, generator=g) for _ in range(reps)])[:n_added]


def scheme_training_set(scheme: str, exp: Experiment) -> TensorDict:
    """The training set of one scheme; the original rows come first.

    Random's noisy copies and the robust schemes' adversarial rows are copies of the same
    training rows (both drawn by :func:`added_rows` from one seed), so these schemes differ only
    in how those histories are perturbed and in the loss. The robust schemes' sets carry
    ``adv_mask`` (True on the added rows).
    """
    from robustgame.datasets.schemes import data_added, random_noise

    cfg, splits = exp.cfg, exp.data.splits
    train = splits["train"].select(keys.HISTORY, keys.FUTURE, keys.X0)
    n = train.batch_size[0]
    n_added = n if cfg.schemes.n_added is None else cfg.schemes.n_added
    if scheme == "original":
        return train
    if scheme == "data_added":
        return data_added(train, splits["extra"], n_added)
    if scheme == "oracle":
        return exp.data_ref(cfg.schemes.oracle, "schemes.oracle").select(keys.HISTORY, keys.FUTURE, keys.X0)
    rows_seed = seed_for(cfg.seed, "added-rows")
    if scheme == "random":
        noise_channels = exp.channels if cfg.schemes.noise_channels == "adversary" else None
        g = torch.Generator().manual_seed(rows_seed)  # random_noise draws the rows first, as added_rows does
        return random_noise(train.cpu(), n_added, exp.data.normalizer, g, std=cfg.schemes.noise_std,
                            channels=noise_channels).to(train.device)
    if scheme in ROBUST_SCHEMES:  # their added rows are the adversary's
        if scheme == "robust_pgd_added":  # Data Added's rows, attacked
            out = data_added(train, splits["extra"], n_added)
        else:
            idx = added_rows(n, n_added, rows_seed).to(train.device)
            out = torch.cat([train, train[idx].clone()], dim=0)
        mask = torch.zeros(out.batch_size[0], dtype=torch.bool, device=out.device)
        mask[n:] = True
        out.set(ADV_MASK, mask)
        return out
    raise ConfigError(f"unknown scheme {scheme!r}")
