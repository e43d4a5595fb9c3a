"""The ARIMA generator in torch: windows regenerated from (μ, α, β, s_0, w), differentiable in w.

The ``arima`` dataset (:mod:`robustgame.datasets.arima`) draws each window with the recursion

    s_{t+1} = μ + α s_t + β w_{t-1} + w_t,    w_{-1} = 0,    t = 0..T-2,

and keeps its inputs per window (:meth:`~robustgame.datasets.arima.ArimaDataset.arma_process`).
:func:`arma11_torch` is the same recursion in torch, in the same order of operations, so in
float64 it reproduces the dataset's windows bit for bit (tested), and it is differentiable in
every input. The series is affine in the innovations, s = s(w = 0) + M w, with the per-window
impulse response :func:`innovation_response` M ``[N, T, T-1]``:

    M[t, j] = ∂s_t/∂w_j = 0 (t ≤ j),   1 (t = j + 1),   α^{t-j-2} (α + β) (t ≥ j + 2),

so a perturbation δw of the innovations of history and future together moves the window by
exactly M δw (:func:`perturbed_windows`): the history the forecaster sees and the future it is
scored on change together, as they do under the OoD shift (larger innovations), which is what
the process-level threat model of design §7.4 perturbs.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor

__all__ = ["arma11_torch", "innovation_response", "perturbed_windows", "process_tensors"]


def _vec(v: Any, n: int, like: Tensor) -> Tensor:
    t = torch.as_tensor(v, dtype=like.dtype, device=like.device)
    return t.expand(n) if t.ndim == 0 else t.reshape(n)


def arma11_torch(mu: Any, alpha: Any, beta: Any, w: Tensor, s0: Any) -> Tensor:
    """:func:`~robustgame.datasets.arima.arma11_recursion` in torch, differentiable.

    Args:
        mu, alpha, beta, s0: ``[N]`` (or scalars).
        w: ``[N, T-1]`` innovations w_0..w_{T-2}.

    Returns:
        ``[N, T]``: s_0..s_{T-1}, in ``w``'s dtype.
    """
    n, steps = w.shape
    mu, alpha, beta, s0 = (_vec(v, n, w) for v in (mu, alpha, beta, s0))
    s = [s0]
    w_prev = torch.zeros_like(s0)
    for t in range(steps):
        s.append(mu + alpha * s[-1] + beta * w_prev + w[:, t])
        w_prev = w[:, t]
    return torch.stack(s, dim=1)


def innovation_response(alpha: Tensor, beta: Tensor, steps: int) -> Tensor:
    """The impulse response M ``[N, steps + 1, steps]`` of the window to its innovations:
    ``M[i, t, j] = ∂s_t/∂w_j`` of window i (module docstring), so s(w + δw) = s(w) + M δw."""
    alpha, beta = alpha.reshape(-1), beta.reshape(-1)
    t = torch.arange(steps + 1, device=alpha.device)
    j = torch.arange(steps, device=alpha.device)
    lag = (t[:, None] - j[None, :]).to(alpha.dtype)  # t - j
    a, b = alpha[:, None, None], beta[:, None, None]
    later = (a + b) * a.pow((lag - 2).clamp_min(0))  # t ≥ j + 2
    return torch.where(lag >= 2, later, torch.where(lag == 1, torch.ones_like(later), torch.zeros_like(later)))


def perturbed_windows(history: Tensor, future: Tensor, response: Tensor, delta_w: Tensor) -> tuple[Tensor, Tensor]:
    """The window ``(history [N, H, 1], future [N, F, 1])`` with its innovations moved by
    ``delta_w`` ``[N, H + F − 1]`` (series units): s + M δw, split at H; differentiable in δw."""
    shift = torch.einsum("ntj,nj->nt", response.to(delta_w), delta_w).unsqueeze(-1)
    h = history.shape[1]
    return history + shift[:, :h].to(history), future + shift[:, h:].to(future)


def process_tensors(arrays: Mapping[str, np.ndarray], dtype: torch.dtype = torch.float64,
                    device: Any = "cpu") -> dict[str, Tensor]:
    """An :meth:`~robustgame.datasets.arima.ArimaDataset.arma_process` dict as tensors (``sigma``
    a 0-d tensor)."""
    return {k: torch.as_tensor(np.asarray(v, dtype=np.float64)).to(device=device, dtype=dtype)
            for k, v in arrays.items()}
