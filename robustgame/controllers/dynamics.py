"""Dynamics helpers shared by tests, benchmarks and configurations."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["double_integrator"]


def double_integrator(dt: float, dims: int = 2) -> tuple[Tensor, Tensor]:
    """The exact zero-order-hold discretisation of a ``dims``-axis double integrator.

    State ``x = [p_1..p_dims, v_1..v_dims]`` (for the lane change, ``[px, py, vx, vy]``),
    control ``u = [a_1..a_dims]``: over one step of length ``dt`` with constant acceleration,
    ``p ← p + dt·v + dt²/2·a`` and ``v ← v + dt·a``.

    Returns:
        ``(A [2·dims, 2·dims], B [2·dims, dims])`` as float64 tensors.
    """
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt!r}")
    if not isinstance(dims, int) or dims < 1:
        raise ValueError(f"dims must be a positive integer, got {dims!r}")
    eye = torch.eye(dims, dtype=torch.float64)
    zero = torch.zeros(dims, dims, dtype=torch.float64)
    A = torch.cat([torch.cat([eye, dt * eye], 1), torch.cat([zero, eye], 1)], 0)
    B = torch.cat([0.5 * dt**2 * eye, dt * eye], 0)
    return A, B
