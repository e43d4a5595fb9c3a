"""Adversaries: ``history [N, H, p] -> history_adv [N, H, p]`` TensorDict modules, registered by name.

Built in: ``mlp`` (the paper's) and ``recurrent`` (a bidirectional GRU by default), network
adversaries that learn one map; and ``pgd``, a per-sample adversary that solves the inner
maximisation for each sample inside the threat model's box. A new network adversary
subclasses :class:`AdversaryBase`, a new per-sample one :class:`PerSampleAdversary`. Every
public module here is imported when the registry is first queried.
"""

from robustgame.adversaries.base import AdversaryBase
from robustgame.adversaries.per_sample import PerSampleAdversary

__all__ = ["AdversaryBase", "PerSampleAdversary"]
