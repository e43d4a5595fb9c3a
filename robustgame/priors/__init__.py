"""Priors: fixed forecasts ``history [N, H, p] -> prior [N, F, q]`` that a ``residual`` forecaster
corrects, registered by name (kind ``"prior"``).

Built in: ``persistence`` (the last value), ``linear_trend`` (a least-squares line over the
last k steps), ``constant_velocity`` (positions move on at their last velocity; needs the
dataset's ``dt`` and channel names). A new one subclasses :class:`PriorBase` and registers
with ``@register("prior", name)``. A prior that does not fit the data raises
:class:`PriorMismatchError` when it is made.
"""

from robustgame.priors.base import PriorBase, PriorContext, PriorMismatchError

__all__ = ["PriorBase", "PriorContext", "PriorMismatchError"]
