"""Closed-loop episode costs of a forecaster + controller: the ``closed_loop`` evaluation condition.

The open-loop conditions score one plan against the true future. Here the forecaster and the
MPC run in a loop for K steps on a long true series (:class:`~robustgame.envs.tracking.SeriesTrackingEnv`):
forecast, plan, apply the first control, observe, re-plan. The per-episode cost is

    Σ_{k=0..K-1} (C x_{k+1} − s_{H+k})ᵀ Q (C x_{k+1} − s_{H+k}) + u_kᵀ R u_k     (Q_F at k = K−1)

the tracking cost of the *true* series actually achieved, plus the effort spent. It is an
absolute cost (not a regret): the perfect forecaster (:class:`~robustgame.envs.policy.TrueFuture`)
gives each episode's reference value, and subtracting it changes no paired comparison.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict
from torch import Tensor

from robustgame.envs.policy import mpc_policy
from robustgame.envs.tracking import SeriesTrackingEnv
from robustgame.errors import ConfigError, InvalidInputError, ShapeError

__all__ = ["closed_loop_costs", "closed_loop_rollout", "long_series"]


def long_series(dataset, split: str, steps: int) -> TensorDict:
    """``{"series": [N, H + F + K, p], "x0": [N, n]}`` for K = ``steps`` closed-loop steps.

    Asks the dataset's ``long_split(split, steps)``; for ARIMA the first H + F values of each
    row are that split's test sample, continued by the same generator (``"test"``: σ,
    ``"ood"``: σ_ood).
    """
    draw = getattr(dataset, "long_split", None)
    if draw is None:
        raise ConfigError(f"dataset {getattr(dataset, 'name', type(dataset).__name__)!r} cannot draw long series "
                          f"for closed-loop episodes (it has no long_split method); drop the closed_loop condition "
                          f"or pass series [N, H + F + K, p] yourself")
    return draw(split, steps)


def _unpack(series: TensorDict | Tensor, x0: Tensor | None) -> tuple[Tensor, Tensor]:
    if isinstance(series, TensorDict):
        if "series" not in series.keys():
            raise InvalidInputError(f"the series TensorDict needs a 'series' entry [N, T, p]; it has "
                                    f"{list(series.keys())}")
        x0 = series.get("x0") if x0 is None and "x0" in series.keys() else x0
        series = series.get("series")
    if x0 is None:
        raise InvalidInputError("pass x0 [N, n] (or a TensorDict with 'series' and 'x0'): the initial states")
    series, x0 = torch.as_tensor(series), torch.as_tensor(x0)
    if series.ndim != 3 or series.shape[0] == 0:
        raise ShapeError(f"series must be [N, T, p] with N >= 1 episodes, got {list(series.shape)}")
    return series, x0


def _steps(steps) -> int:
    """``steps`` as a positive ``int``, else an :class:`InvalidInputError` saying what it is."""
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise InvalidInputError(f"steps (closed-loop steps per episode, K) must be a positive integer, got "
                                f"{steps!r}; pass steps >= 1, at most T - H - F for series of T steps")
    return int(steps)


def _history_len(series: Tensor, controller, steps: int, history_len: int | None, forecaster) -> int:
    """H: given, the forecaster's, or what a series of exactly H + F + K steps leaves."""
    H = history_len if history_len is not None else getattr(forecaster, "history_len", None)
    if H is not None:
        return H  # SeriesTrackingEnv checks it against the series' length
    T, F = series.shape[1], controller.horizon
    H = T - F - steps
    if H < 1:
        raise ShapeError(f"series has T = {T} steps, too few for K = {steps} closed-loop steps with the "
                         f"controller's horizon F = {F}: T must be at least H + F + K with H >= 1 history step "
                         f"(here {F + steps + 1}); pass "
                         + (f"steps <= {T - F - 1} or " if T - F - 1 >= 1 else "")
                         + "longer series (long_series(dataset, split, steps) draws series of H + F + K steps)")
    return H


def closed_loop_rollout(forecaster, controller, series: TensorDict | Tensor, steps: int, adversary=None, *,
                        x0: Tensor | None = None, history_len: int | None = None, reference_channels=None,
                        dtype: torch.dtype = torch.float64) -> TensorDict:
    """The rollout TensorDict ``[N, K]`` of :func:`closed_loop_costs` (one batch, for plots)."""
    series, x0 = _unpack(series, x0)
    steps = _steps(steps)
    H = _history_len(series, controller, steps, history_len, forecaster)
    env = SeriesTrackingEnv(controller, series, x0, H, steps, horizon=controller.horizon,
                            reference_channels=reference_channels, dtype=dtype)
    policy = mpc_policy(forecaster, controller, adversary)
    for m in (forecaster, adversary):
        if isinstance(m, torch.nn.Module):
            m.eval()
    return env.rollout(steps, policy, break_when_any_done=False)


@torch.no_grad()
def closed_loop_costs(forecaster, controller, series: TensorDict | Tensor, steps: int, adversary=None, *,
                      x0: Tensor | None = None, history_len: int | None = None, reference_channels=None,
                      batch_size: int = 1024) -> Tensor:
    """Per-episode closed-loop cost ``[N]`` (float64, CPU; module docstring).

    Args:
        forecaster: a TensorDict forecaster (reads ``"history"``), or :class:`TrueFuture`.
        controller: the MPC that plans at every step; its problem is also the plant.
        series: ``{"series": [N, T, p], "x0": [N, n]}`` (e.g. :func:`long_series`) or a tensor
            ``[N, T, p]`` with ``x0``; T ≥ H + F + K.
        steps: K closed-loop steps per episode (a positive integer).
        adversary: optional module perturbing the observed history at every step.
        history_len: H (default: the forecaster's ``history_len``, else T − F − K).
        reference_channels: the series channels tracked (default all).
        batch_size: episodes run at once.

    Raises:
        InvalidInputError: ``steps`` or ``batch_size`` not a positive integer; NaN or inf in
            the series or x0.
        ShapeError: series too short for K steps (T < H + F + K), or of the wrong shape.
    """
    series, x0 = _unpack(series, x0)
    steps = _steps(steps)
    _history_len(series, controller, steps, history_len, forecaster)  # before any batch runs
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise InvalidInputError(f"batch_size (episodes run at once) must be a positive integer, got {batch_size!r}")
    x0 = x0.expand(series.shape[0], -1) if x0.ndim == 1 else x0
    parts = []
    for start in range(0, series.shape[0], batch_size):
        sl = slice(start, start + batch_size)
        td = closed_loop_rollout(forecaster, controller, series[sl], steps, adversary, x0=x0[sl],
                                 history_len=history_len, reference_channels=reference_channels)
        parts.append(-td.get(("next", "reward")).sum(dim=(1, 2)))
    return torch.cat(parts).to("cpu", torch.float64)
