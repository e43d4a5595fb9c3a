"""A split of the run's dataset, optionally made with other dataset arguments.

The one mechanism behind extra test sets, the validation set and the oracle's training set:
a configuration names a split and, where it differs from the run's own, the dataset arguments
(another seed for a fresh draw, another noise level). The driver resolves it
(``Experiment.data_ref``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["DataRef"]


@dataclass
class DataRef:
    """A split of the run's dataset, optionally made with other dataset arguments: the one
    mechanism behind extra test sets, the validation set and the oracle's training set::

        {split: ood, dataset: {sigma_ood: 0.1, seed: 123}}

    Attributes:
        split: a split name of the dataset (``train``, ``test``, ``ood``, ``extra``, ...).
        dataset: arguments that override the ``dataset`` section's for this set (e.g. another
            ``seed`` for a fresh draw, another noise level); ``{}``: the run's own dataset.
    """

    split: str
    dataset: dict[str, Any] = field(default_factory=dict)
