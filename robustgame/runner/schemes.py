"""The runner's side of the training schemes (:mod:`robustgame.schemes`): making them from the
configuration, their roles in the comparison, and what their training sets share.

Every scheme but Original and Oracle trains on the original set plus ``n_added`` more rows:
Data Added on fresh draws of the training distribution, Random on noisy copies of training
histories, ``robust`` and ``robust_pgd`` on copies of the *same* training rows, which their
adversary perturbs (flagged in ``adv_mask``), and ``robust_pgd_added`` on Data Added's fresh
draws, which its adversary perturbs (robustness and more data together). Oracle trains on a set
drawn from the shifted distribution (``schemes.oracle``), to measure how much headroom there is.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Iterable

import torch
from tensordict import TensorDict

from robustgame.registry import make, spec
from robustgame.schemes.base import SchemeBase

if TYPE_CHECKING:
    from robustgame.runner.build import Experiment
    from robustgame.runner.config import ExperimentConfig

__all__ = ["added_rows", "build_scheme", "n_added", "scheme_class", "scheme_training_set", "with_role"]


def scheme_class(name: str) -> type[SchemeBase]:
    """The class registered as scheme ``name`` (suggests close names if unknown)."""
    return spec("scheme", name).factory


def build_scheme(cfg: "ExperimentConfig", name: str) -> SchemeBase:
    """The scheme ``name``, made with its options from ``schemes.options``."""
    scheme = make("scheme", name, **cfg.schemes.options.get(name, {}))
    if not isinstance(scheme, SchemeBase):
        raise TypeError(f"scheme {name!r} is registered as {type(scheme).__name__}, which is not a SchemeBase; "
                        f"subclass robustgame.schemes.SchemeBase")
    scheme.name = name
    return scheme


def with_role(names: Iterable[str], role: str) -> list[str]:
    """The schemes of ``names`` whose role is ``role`` (``baseline``, ``robust``, ``reference``), in order."""
    return [n for n in names if scheme_class(n).role == role]


def n_added(exp: "Experiment") -> int:
    """``schemes.n_added``, or the number of training rows where it is ``None``."""
    n = exp.cfg.schemes.n_added
    return exp.data.splits["train"].batch_size[0] if n is None else n


def added_rows(n_train: int, n_added: int, seed: int) -> torch.Tensor:
    """Indices ``[n_added]`` of the training rows that Random copies with noise and the robust
    schemes hand to their adversary: a seeded permutation, repeated if ``n_added > n_train``."""
    g = torch.Generator().manual_seed(seed)
    reps = math.ceil(n_added / n_train)
    return torch.cat([torch.randperm(n_train, generator=g) for _ in range(reps)])[:n_added]


def scheme_training_set(scheme: str, exp: "Experiment") -> TensorDict:
    """The training set of the scheme named ``scheme`` in ``exp``'s configuration; the original
    rows come first. The robust schemes' sets carry ``adv_mask`` (True on the added rows)."""
    return build_scheme(exp.cfg, scheme).training_set(exp)
