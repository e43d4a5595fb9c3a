"""Seeds derived from a run's seed and a label, so each phase's randomness is its own."""

from __future__ import annotations

__all__ = ["seed_for"]


def seed_for(base: int, label: str) -> int:
    """A seed for one phase or model, fixed by the run's seed and a label (stable across
    processes, unlike ``hash``), so each phase's randomness is independent of what ran before it."""
    h = 0
    for ch in label:
        h = (h * 131 + ord(ch)) % 1_000_003
    return (int(base) * 1_000_003 + h) % (2**63 - 1)
