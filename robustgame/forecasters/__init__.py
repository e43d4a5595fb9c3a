"""Forecasters: ``history [N, H, p] -> forecast [N, F, q]`` TensorDict modules, registered by name.

Built in: ``mlp`` (the paper's), ``lstm``, ``transformer``, and ``residual`` (any of them
correcting a prior of :mod:`robustgame.priors`). A new one subclasses :class:`ForecasterBase`.
Every public module here is imported when the registry is first queried.
"""

from robustgame.forecasters.base import ForecasterBase

__all__ = ["ForecasterBase"]
