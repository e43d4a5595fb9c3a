"""Adversaries: ``history [N, H, p] -> history_adv [N, H, p]`` TensorDict modules, registered by name.

Built in: ``mlp`` (the paper's) and ``recurrent`` (a bidirectional GRU by default). A new one
subclasses :class:`AdversaryBase`. Every public module here is imported when the registry is
first queried.
"""

from robustgame.adversaries.base import AdversaryBase

__all__ = ["AdversaryBase"]
