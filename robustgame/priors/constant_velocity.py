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
        self._build_frame(names, [src[j] for j in range(out_channels) if moving[j]],
                          [vel_src[j] for j in range(out_channels) if moving[j]])

    def _build_frame(self, names: list[str], ego_pos: list[int], ego_vel: list[int]) -> None:
        """The frame that moves with the ego: for each history channel, the ego channel it is
        measured from, the ego velocity it moves on with, and whether it moves (see :meth:`_frame`)."""
        ref: dict[int, tuple[int, int, bool]] = {}
        for p, v in zip(ego_pos, ego_vel):  # the ego's own pairs, whatever their names
            ref[p], ref[v] = (p, v, True), (v, v, False)
        # other cars' channels follow the ego's pair of the same axis, by the <prefix>p<axis> /
        # <prefix>v<axis> convention (other_px with ego_px)
        by_axis = {_axis(names[p], "p"): (p, v) for p, v in zip(ego_pos, ego_vel)}
        by_axis.pop(None, None)  # ego positions named outside the convention match no other channel
        for c, name in enumerate(names):
            if c in ref:
                continue
            a_pos, a_vel = _axis(name, "p"), _axis(name, "v")
            if a_pos in by_axis:  # a position on an axis the ego moves along
                p, v = by_axis[a_pos]
                ref[c] = (p, v, True)
            elif a_vel in by_axis:  # a velocity on such an axis
                v = by_axis[a_vel][1]
                ref[c] = (v, v, False)
            else:  # anything else holds its own last value
                ref[c] = (c, c, False)
        base, vel, moves = zip(*(ref[c] for c in range(len(names))))
        self.register_channels("frame_base", list(base))
        self.register_channels("frame_vel", list(vel))
        H = self.history_len
        # τ·dt ≤ 0 at history step τ = t − (H − 1) for positions, 0 for the rest: [H, p]
        back = self.dt * torch.arange(-(H - 1), 1, dtype=torch.float64)[:, None] * torch.tensor(moves)
        self.register_buffer("frame_steps", back, persistent=False)

    def _prior(self, history: Tensor) -> Tensor:
        last = history[:, -1]  # [N, p]
        pos, vel = last.index_select(-1, self.src), last.index_select(-1, self.vel_src)  # [N, q] each
        return pos[:, None] + self.steps.to(history.dtype) * vel[:, None]

    def _frame(self, history: Tensor) -> Tensor:
        """The frame of the ego at its last step, moving at its last velocity: a position on an
        axis the ego moves along (its own or another car's, ``other_px``) is measured from
        ``ego_pos_last + τ · dt · ego_vel_last`` (τ = −(H−1)..0 steps back), a velocity on such an
        axis from ``ego_vel_last``; any other channel from its own last value. A speed shared by
        every car then leaves the relative history unchanged (Galilean invariance)."""
        last = history[:, -1]  # [N, p]
        base, vel = last.index_select(-1, self.frame_base), last.index_select(-1, self.frame_vel)
        return base[:, None] + self.frame_steps.to(history.dtype) * vel[:, None]

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, dt={self.dt}, moving={self.moving}"


def _axis(name: str, kind: str) -> str | None:
    """The axis of a channel named ``<prefix><kind><axis>`` (``other_px`` -> ``x`` for kind ``p``)."""
    m = re.fullmatch(rf"(.*){kind}([A-Za-z0-9])", name)
    return None if m is None else m.group(2)
