"""The runner's side of the training schemes (:mod:`robustgame.schemes`): making them from the
configuration and checking them, their roles and order in the comparison, and the rows the
schemes that add ``n_added`` examples share (Random copies them with noise, the robust schemes
hand them to their adversary).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Iterable, Mapping

import torch
from tensordict import TensorDict

from robustgame.errors import ConfigError
from robustgame.registry import make, spec
from robustgame.configuration.schema import BASELINES, ROBUST_SCHEMES
from robustgame.schemes.base import ROLES, SchemeBase

if TYPE_CHECKING:
    from robustgame.runner.build import Experiment
    from robustgame.configuration.loader import ExperimentConfig

__all__ = ["RESERVED_NAMES", "added_rows", "build_scheme", "n_added", "robust_order", "scheme_class", "scheme_roles",
           "scheme_training_set"]

#: Names no scheme may have: the run's own phases (``pretrain``, ``evaluate``, ``equilibrium``)
#: and models (``pretrained``, every scheme's start; ``adversary``, the paper game's).
RESERVED_NAMES: tuple[str, ...] = ("pretrain", "pretrained", "adversary", "evaluate", "equilibrium")



def scheme_class(name: str) -> type[SchemeBase]:
    """The class registered as scheme ``name``, checked to be a usable :class:`SchemeBase`
    (an unknown name suggests close ones)."""
    cls = spec("scheme", name).factory
    if not (isinstance(cls, type) and issubclass(cls, SchemeBase)):
        raise ConfigError(f"scheme {name!r} is registered as {cls!r}, which is not a subclass of "
                          f"robustgame.schemes.SchemeBase; register the class, not a factory function")
    if cls.role not in ROLES:
        raise ConfigError(f"scheme {name!r} has role {cls.role!r}; a scheme's role is one of {ROLES}")
    if not isinstance(cls.stage, int) or isinstance(cls.stage, bool) or cls.stage < 0:
        raise ConfigError(f"scheme {name!r} has stage {cls.stage!r}; a stage is an integer >= 0 (0: needs only the "
                          f"pre-trained forecaster, 1: may read the stage-0 schemes' models)")
    return cls


def scheme_roles(schemes: Iterable[str], roles: Mapping[str, str] | None = None) -> dict[str, str]:
    """Each scheme's role, as ``roles`` (a results.json's) gives it; without ``roles`` (an older
    results.json), the built-in schemes' (any other name counts as a reference)."""
    if roles is not None:
        return {s: roles.get(s, "reference") for s in schemes}
    return {s: "baseline" if s in BASELINES else "robust" if s in ROBUST_SCHEMES else "reference"
            for s in schemes}


def robust_order(schemes: Iterable[str], roles: Mapping[str, str]) -> list[str]:
    """The robust schemes of ``schemes``: the built-in ones first (``robust``, ``robust_pgd``,
    ``robust_pgd_added``), then the others in the order given. The first is the one a run's
    headline comparison (``improvement_pct``) and a sweep's top-level numbers are about."""
    names = list(schemes)
    robust = [s for s in names if roles.get(s) == "robust"]
    return [s for s in ROBUST_SCHEMES if s in robust] + [s for s in robust if s not in ROBUST_SCHEMES]


def build_scheme(cfg: "ExperimentConfig", name: str) -> SchemeBase:
    """The scheme ``name`` (its class checked by :func:`scheme_class`), made with its options
    from ``schemes.options``."""
    scheme_class(name)
    scheme = make("scheme", name, **cfg.schemes.options.get(name, {}))
    scheme.name = name
    return scheme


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
