"""Constant velocity: positions move on with their last observed velocity, everything else holds."""

from __future__ import annotations

import re
from typing import Any, Mapping

import torch
from torch import Tensor

from robustgame.errors import ConfigError
from robustgame.priors.base import PriorBase, PriorMismatchError
from robustgame.registry import register

__all__ = ["ConstantVelocity", "velocity_name_candidates"]


def velocity_name_candidates(position: str) -> list[str]:
    """Names the velocity of channel ``position`` may have: ``<prefix>p<axis>`` -> ``<prefix>v<axis>``
    (``ego_px`` -> ``ego_vx``) and ``<axis>`` -> ``v<axis>`` (``x`` -> ``vx``)."""
    out = []
    m = re.fullmatch(r"(.*)p([A-Za-z0-9])", position)
    if m:
        out.append(f"{m.group(1)}v{m.group(2)}")
    out.append(f"v{position}")
    return out


@register("prior", "constant_velocity")
class ConstantVelocity(PriorBase):
    """The last observed state rolled out at constant velocity, ``dt`` seconds a step.

    For a future channel that is a position with a velocity channel in the history,
    ``prior[:, k-1, j] = pos_last + k · dt · vel_last`` (k = 1..F); every other future channel
    (velocities included) keeps its last value. Which channels pair up is read from the
    dataset's channel names (see :func:`velocity_name_candidates`) or from ``velocities``;
    nothing depends on the channel order. On the lane change the future is the ego's
    ``[px, py, vx, vy]``: px, py move on, vx, vy hold.

    Args:
        velocities: optional ``{position channel name: velocity channel name}`` for names the
            convention does not cover.
        dataset_info: must give ``dt`` and the channel names (``DatasetInfo`` has both).

    Raises:
        PriorMismatchError: no ``dt``, no channel names, or no future position channel with a
            velocity channel in the history.
    """

    def __init__(self, history_len: int, in_channels: int, horizon: int, out_channels: int,
                 velocities: Mapping[str, str] | None = None, *, dataset_info: Any = None) -> None:
        super().__init__(history_len, in_channels, horizon, out_channels, dataset_info=dataset_info)
        c = self.context
        if dataset_info is None:
            raise PriorMismatchError("constant_velocity was given no dataset_info: it needs the dataset's time step "
                                     "and channel names (pass dataset_info=dataset.info, or a mapping with dt and "
                                     "channel_names)")
        if c.dt is None or not c.dt > 0:
            raise PriorMismatchError(f"constant_velocity needs the time step: dataset_info.dt must be > 0 seconds, "
                                     f"got {c.dt!r} (this dataset has no physical clock; use persistence or "
                                     f"linear_trend)")
        if not c.channel_names:
            raise PriorMismatchError("constant_velocity needs the history's channel names (dataset_info."
                                     "channel_names) to find position and velocity channels")
        if velocities is not None and (not isinstance(velocities, Mapping)
                                       or not all(isinstance(k, str) and isinstance(v, str)
                                                  for k, v in velocities.items())):
            raise ConfigError(f"velocities must map position channel names to velocity channel names, "
                              f"got {velocities!r}")
        names = list(c.channel_names)
        for v in (velocities or {}).values():
            if v not in names:
                raise PriorMismatchError(f"constant_velocity: velocity channel {v!r} is not a history channel "
                                         f"{names}")
        self.dt = float(c.dt)
        src = self.source_channels()
        vel_src, moving = [], []
        for j, name in enumerate(self.future_names()):
            cands = [velocities[name]] if velocities and name in velocities else velocity_name_candidates(name)
            found = next((names.index(v) for v in cands if v in names and names.index(v) != src[j]), None)
            vel_src.append(src[j] if found is None else found)
            moving.append(found is not None)
        if not any(moving):
            raise PriorMismatchError(f"constant_velocity: no future channel {self.future_names()} is a position "
                                     f"with a velocity channel among the history channels {names} (expected e.g. "
                                     f"'ego_px' with 'ego_vx'); pass velocities={{position: velocity}} or use "
                                     f"persistence")
        self.register_channels("src", src)
        self.register_channels("vel_src", vel_src)
        self.moving = [self.future_names()[j] for j in range(out_channels) if moving[j]]
        # step k·dt for positions, 0 for channels that hold: [F, q]
        steps = self.dt * torch.arange(1, horizon + 1, dtype=torch.float64)[:, None] * torch.tensor(moving)
        self.register_buffer("steps", steps, persistent=False)  # float64 until the module is cast

    def _prior(self, history: Tensor) -> Tensor:
        last = history[:, -1]  # [N, p]
        pos, vel = last.index_select(-1, self.src), last.index_select(-1, self.vel_src)  # [N, q] each
        return pos[:, None] + self.steps.to(history.dtype) * vel[:, None]

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, dt={self.dt}, moving={self.moving}"
