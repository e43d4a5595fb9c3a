"""``sensor_dropout``: an evaluation condition that corrupts the histories as a sensor does.

A sensor that drops frames leaves the estimator holding its last reading. On the original test
set, each history step after the first is lost with probability ``rate`` (all channels of that
step together, one draw per example and step, seeded by the run's seed), and a lost step
repeats the last step that arrived. Every scheme sees the same corrupted histories, and each is
scored by robustgame's reported cost with its forecast made from them.

In a configuration::

    evaluation:
      conditions: [original, sensor_dropout]
    sensor_dropout:
      rate: 0.3
"""

from __future__ import annotations

from typing import Any

import torch

from robustgame import keys, register
from robustgame.conditions.base import ConditionBase, prepared_split
from robustgame.errors import ConfigError
from robustgame.seeding import seed_for

__all__ = ["SensorDropout", "hold_last"]


def hold_last(history: torch.Tensor, lost: torch.Tensor) -> torch.Tensor:
    """``history`` ``[N, H, p]`` with every lost step (``lost`` ``[N, H]``, bool) replaced by the
    last step before it that was not lost. Step 0 is always kept (there is nothing to hold)."""
    if history.ndim != 3 or lost.shape != history.shape[:2]:
        raise ValueError(f"hold_last takes history [N, H, p] and lost [N, H], got {tuple(history.shape)} and "
                         f"{tuple(lost.shape)}")
    H = history.shape[1]
    steps = torch.arange(H, device=history.device).expand_as(lost)
    kept = torch.where(lost & (steps > 0), torch.zeros_like(steps), steps)
    source = torch.cummax(kept, dim=1).values  # the last kept step at or before each step
    return torch.gather(history, 1, source.unsqueeze(-1).expand_as(history))


@register("condition", "sensor_dropout")
class SensorDropout(ConditionBase):
    """The original test set with a share ``rate`` of history steps lost, the last value held.

    Args:
        rate: the probability that a history step (after the first) is lost, in [0, 1).
    """

    label = "Sensor dropout"
    splits = ("test",)

    def __init__(self, rate: float = 0.2) -> None:
        super().__init__()
        self.rate = rate

    @classmethod
    def check_config(cls, cfg: Any, name: str) -> None:
        rate = cfg.section(cls.section or name).rate
        if not 0.0 <= rate < 1.0:
            raise ConfigError(f"{name}.rate must be in [0, 1) (the share of history steps lost), got {rate}")

    def prepare(self, ctx: Any, cache: dict[str, Any]) -> Any:
        test = prepared_split(ctx, cache, "test")
        history = test.get(keys.HISTORY)
        g = torch.Generator().manual_seed(seed_for(ctx.cfg.seed, f"{self.name}-lost"))
        lost = (torch.rand(history.shape[:2], generator=g) < self.rate).to(history.device)
        out = test.clone(recurse=False)
        out.set(keys.HISTORY_ADV, hold_last(history, lost))
        return out
