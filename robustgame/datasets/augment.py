"""Training-set transforms of the baseline training schemes (design §4).

Every scheme adds the same number ``n_added`` of new examples to the original training
set; the runner passes the number the Robust scheme adds (one adversarial history per
training sample gives ``n_added = len(train)``, which the ``"extra"`` splits are sized for):

* **Data Added** (:func:`data_added`): ``n_added`` fresh samples of the training
  distribution, taken in order from the dataset's ``"extra"`` split.
* **Random** (:func:`random_noise`): ``n_added`` training samples (drawn without replacement,
  cycling through fresh permutations when ``n_added`` exceeds the training set) whose
  histories get zero-mean, unit-variance Gaussian noise added at every step **in normalised
  units**, i.e. ``h' = denormalize(normalize(h) + ε)``, ε ~ 𝒩(0, 1). Their futures and x0 are
  the originals: the noise models a corrupted observation of the past, not a different
  world (x0 is the controller's true current state).

Both return a new TensorDict ``train ∪ added`` with ``len(train) + n_added`` samples, the
originals first.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDict

from robustgame import keys
from robustgame.datasets.base import Normalizer
from robustgame.errors import ConfigError, ShapeError

__all__ = ["data_added", "random_noise"]


def _check_n(n_added) -> int:
    if isinstance(n_added, bool) or not isinstance(n_added, int) or n_added < 0:
        raise ConfigError(f"n_added must be a non-negative integer, got {n_added!r}.")
    return n_added


def _check_td(td: TensorDict, what: str) -> None:
    missing = [k for k in (keys.HISTORY, keys.FUTURE, keys.X0) if k not in td.keys()]
    if missing:
        raise ShapeError(f"{what} lacks the entries {missing}; expected a dataset split with history, future, x0.")
    if td.batch_dims != 1:
        raise ShapeError(f"{what} must have batch_size [N], got {list(td.batch_size)}.")


def data_added(train_td: TensorDict, extra_td: TensorDict, n_added: int) -> TensorDict:
    """``train`` followed by the first ``n_added`` samples of ``extra`` (fresh training-distribution draws).

    Raises:
        ConfigError: ``extra`` has fewer than ``n_added`` samples (make the dataset with a
            larger ``n_extra``).
        ShapeError: the two sets do not have the same entries and per-sample shapes.
    """
    n_added = _check_n(n_added)
    _check_td(train_td, "train_td")
    _check_td(extra_td, "extra_td")
    if extra_td.batch_size[0] < n_added:
        raise ConfigError(f"data_added needs {n_added} extra samples but the extra split has "
                          f"{extra_td.batch_size[0]}; make the dataset with n_extra >= {n_added}.")
    for k in (keys.HISTORY, keys.FUTURE, keys.X0):
        if train_td[k].shape[1:] != extra_td[k].shape[1:]:
            raise ShapeError(f"{k}: train samples have shape {list(train_td[k].shape[1:])}, extra samples "
                             f"{list(extra_td[k].shape[1:])}.")
    return torch.cat([train_td.select(keys.HISTORY, keys.FUTURE, keys.X0),
                      extra_td[:n_added].select(keys.HISTORY, keys.FUTURE, keys.X0)], dim=0)


def random_noise(train_td: TensorDict, n_added: int, normalizer: Normalizer, generator: torch.Generator | None = None,
                 *, std: float = 1.0, channels: Sequence[int] | None = None) -> TensorDict:
    """``train`` followed by ``n_added`` noisy copies of training samples (the Random scheme).

    Args:
        train_td: the training split ``{history [N,H,p], future, x0}``.
        n_added: how many noisy samples to add.
        normalizer: the dataset's normalizer (the noise is unit-variance in its units).
        generator: torch generator for the choice of samples and the noise (seed it for
            reproducibility).
        std: noise standard deviation in normalised units (1, as in the paper).
        channels: history channels that get noise (``None``: all). Passing the dataset's
            ``adversary_channels`` makes Random perturb the same channels as the adversary.

    The rows are drawn first, as
    ``torch.cat([torch.randperm(N, generator=generator) for _ in range(ceil(n_added / N))])[:n_added]``,
    and the noise after them from the same generator (a stable contract: the runner picks the
    Robust scheme's rows the same way, so Random and Robust perturb the same training rows).
    """
    n_added = _check_n(n_added)
    _check_td(train_td, "train_td")
    n = train_td.batch_size[0]
    if n == 0 and n_added > 0:
        raise ConfigError("random_noise needs a non-empty training set to copy from.")
    hist = train_td[keys.HISTORY]
    p = hist.shape[-1]
    mask = torch.ones(p, dtype=torch.bool)
    if channels is not None:
        idx = list(channels)
        if any((not isinstance(c, int)) or c < 0 or c >= p for c in idx):
            raise ConfigError(f"channels must be indices in [0, {p}), got {idx}.")
        mask = torch.zeros(p, dtype=torch.bool)
        mask[idx] = True
    reps = -(-n_added // n) if n else 0  # ceil: whole permutations, then cut
    perm = [torch.randperm(n, generator=generator) for _ in range(reps)]
    pick = torch.cat(perm)[:n_added] if perm else torch.zeros(0, dtype=torch.long)
    base = train_td.select(keys.HISTORY, keys.FUTURE, keys.X0)
    added = base[pick].clone()
    h = added[keys.HISTORY]
    noise = torch.randn(h.shape, generator=generator, dtype=h.dtype) * std
    noise = noise * mask.to(h.dtype)
    noisy = normalizer.denormalize_history(normalizer.normalize_history(h) + noise)
    # channels without noise are copied bit for bit (the affine round trip could round them)
    added[keys.HISTORY] = torch.where(mask, noisy, h)
    return torch.cat([base, added], dim=0)
