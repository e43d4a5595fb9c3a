"""Closed-loop evaluation: the forecaster and MPC as a torchrl policy in receding-horizon environments.

* :class:`SeriesTrackingEnv`: a batched torchrl ``EnvBase`` replaying long true series; the
  state moves by the controller's own (A, B, C, E) and the reward is the negative stage cost
  of tracking the true series;
* :func:`mpc_policy`: (adversary →) forecaster → controller → first control, a
  ``TensorDictSequential`` for ``env.rollout(K, policy)``; :class:`TrueFuture` is the perfect
  forecaster;
* :func:`closed_loop_costs`: per-episode closed-loop costs ``[N]``, the ``closed_loop``
  evaluation condition; :func:`long_series` draws a dataset's long series.

Example::

    >>> ds = make("dataset", "arima", n_test=8)
    >>> series = long_series(ds, "test", steps=10)          # [8, H + F + 10, 1]
    >>> costs = closed_loop_costs(forecaster, controller, series, steps=10)   # [8]
"""

from __future__ import annotations

from robustgame.envs.episodes import closed_loop_costs, closed_loop_rollout, long_series
from robustgame.envs.policy import FirstControl, TrueFuture, Wired, mpc_policy
from robustgame.envs.tracking import SeriesTrackingEnv

__all__ = ["SeriesTrackingEnv", "mpc_policy", "TrueFuture", "Wired", "FirstControl", "closed_loop_costs",
           "closed_loop_rollout", "long_series"]
