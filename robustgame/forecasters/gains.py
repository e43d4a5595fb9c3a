"""How a forecast moves with its history: the gains ∂ŝ/∂s_H, and what they say about robustness.

For each example, ``w [H]`` is the derivative of the forecast's mean over its first ``lead``
steps (one output channel) with respect to one input channel of the history, step by step.
Four numbers summarise it, each the first-order answer to a question about a shift:

* ``total`` = Σ_h w_h: how far the forecast moves when the whole history moves by one unit
  (a level shift; 1 for a forecaster that follows the level one-for-one);
* ``recent`` = the sum over the last ``recent`` steps: how much of that rests on the newest values;
* ``l1`` = Σ_h |w_h|: the most a perturbation of at most one unit per step (a box, the threat
  model of the ``attack`` condition) can move the forecast, reached at δ = sign(w);
* ``l2`` = ‖w‖₂: the standard deviation by which independent noise of unit standard deviation on
  every step moves it.

A box attack cannot tell a forecaster that averages many steps from one that reads the last
value (both have ``l1`` = 1 when the weights are positive and sum to 1), while independent
noise can (``l2`` = 1/√H against 1): the two kinds of robustness reward different forecasters.

Example::

    >>> run = robustgame.load_run("runs/arima")
    >>> ood = run.dataset().split("ood")
    >>> g = history_gains(run.forecaster("robust_pgd"), ood["history"], lead=5, recent=5)
    >>> g.l1.mean(), g.l2.mean()
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from robustgame.errors import InvalidInputError, ShapeError

__all__ = ["HistoryGains", "history_gains"]


@dataclass(frozen=True)
class HistoryGains:
    """Per-example gains of one forecaster (each ``[N]``) and the weights they summarise
    (``weights [N, H]``), in forecast units per history unit."""

    weights: Tensor
    total: Tensor
    recent: Tensor
    l1: Tensor
    l2: Tensor

    def means(self) -> dict[str, float]:
        """The mean of each summary over the examples."""
        return {k: float(getattr(self, k).mean()) for k in ("total", "recent", "l1", "l2")}


def history_gains(forecaster, history: Tensor, *, lead: int | None = None, recent: int = 5, out_channel: int = 0,
                  in_channel: int = 0, batch_size: int = 1024) -> HistoryGains:
    """The gains of ``forecaster`` on ``history [N, H, p]`` (module docstring).

    Args:
        forecaster: a forecaster (its ``predict``) or any module ``[N, H, p] -> [N, F, q]`` (a
            prior) that treats examples independently, as every registered one does in eval mode.
        history: ``[N, H, p]`` in physical units.
        lead: the forecast steps averaged, the first ``lead`` (``None``: all F).
        recent: the newest history steps that ``recent`` sums.
        out_channel, in_channel: which forecast channel, and which history channel it is
            differentiated by.
        batch_size: examples per backward pass.

    Raises:
        ShapeError: ``history`` is not ``[N, H, p]``, or a channel or step count is out of range.
        InvalidInputError: ``history`` has NaN or infinite entries.
    """
    if history.dim() != 3:
        raise ShapeError(f"history must be [N, H, p], got {list(history.shape)}")
    n, h, p = history.shape
    if not torch.isfinite(history).all():
        raise InvalidInputError("history has NaN or infinite entries; the gains are derivatives at finite points")
    if not 0 <= in_channel < p:
        raise ShapeError(f"in_channel={in_channel} is out of range for a history with p = {p} channels")
    if not 1 <= recent <= h:
        raise ShapeError(f"recent={recent} must be between 1 and H = {h}")
    predict = getattr(forecaster, "predict", forecaster)
    rows = []
    for start in range(0, n, batch_size):
        x = history[start:start + batch_size].detach().clone().requires_grad_(True)
        with torch.enable_grad():
            y = predict(x)
            if y.dim() != 3:
                raise ShapeError(f"the forecaster must return [N, F, q], got {list(y.shape)}")
            f, q = y.shape[1:]
            if not 0 <= out_channel < q:
                raise ShapeError(f"out_channel={out_channel} is out of range for a forecast with q = {q} channels")
            steps = f if lead is None else lead
            if not 1 <= steps <= f:
                raise ShapeError(f"lead={lead} must be between 1 and F = {f}")
            # the examples are independent, so the gradient of the batch's sum is each row's own
            (g,) = torch.autograd.grad(y[:, :steps, out_channel].mean(dim=1).sum(), x)
        rows.append(g[..., in_channel].detach())
    w = torch.cat(rows)
    return HistoryGains(weights=w, total=w.sum(1), recent=w[:, h - recent:].sum(1), l1=w.abs().sum(1),
                        l2=w.pow(2).sum(1).sqrt())
