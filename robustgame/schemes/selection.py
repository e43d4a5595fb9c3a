"""Model selection on validation data: keep the best iterate, stop early (design §6).

A game scheme's last iterate is not its best: robust training overfits late (Rice et al.,
2020), and the lane-change game's forecaster degrades after about 900 iterations. The standard
remedy is to score the iterates on a validation split from the *training* distribution (never a
test set) and keep the best one. :class:`Selection` does that for any trainer: the trainer
calls :meth:`Selection.check` every step, and at the end loads :attr:`Selection.best_state`.
"""

from __future__ import annotations

import copy
import math
from typing import Any, Callable

__all__ = ["Selection"]


class Selection:
    """Keep the iterate with the lowest validation score; optionally stop after ``patience``
    checks without improvement.

    Args:
        score: ``() -> float``, the validation score of the current iterate (lower is better).
        snapshot: ``() -> state``, what to keep of the current iterate (e.g. the forecaster's
            ``state_dict``); it is deep-copied.
        every: steps between checks (the trainer also checks at its last step).
        patience: checks without improvement before :meth:`check` asks to stop (``None``: never).

    Example (a scripted sequence of scores; the third iterate is the best)::

        >>> scores = iter([3.0, 2.0, 1.0, 4.0])
        >>> sel = Selection(lambda: next(scores), lambda: "state", every=1)
        >>> [sel.check(step) for step in (1, 2, 3, 4)]
        [False, False, False, False]
        >>> sel.best_step
        3
    """

    def __init__(self, score: Callable[[], float], snapshot: Callable[[], Any], every: int,
                 patience: int | None = None) -> None:
        if every < 1:
            raise ValueError(f"every must be ≥ 1, got {every}")
        if patience is not None and patience < 1:
            raise ValueError(f"patience must be ≥ 1 or None, got {patience}")
        self.score_fn = score
        self.snapshot_fn = snapshot
        self.every = int(every)
        self.patience = patience
        self.best_score = math.inf
        self.best_step: int | None = None
        self.best_state: Any = None
        self.since_best = 0
        self.history: list[tuple[int, float]] = []

    def due(self, step: int, last: bool = False) -> bool:
        """Whether step ``step`` is a check (every ``every`` steps, and the last one)."""
        return step % self.every == 0 or last

    def check(self, step: int, last: bool = False) -> bool:
        """Score the current iterate if ``step`` is due; keep it if it is the best so far.

        Returns:
            whether to stop early (``patience`` checks in a row without improvement).
        """
        if not self.due(step, last):
            return False
        value = float(self.score_fn())
        self.history.append((int(step), value))
        if math.isfinite(value) and value < self.best_score:
            self.best_score, self.best_step = value, int(step)
            self.best_state = copy.deepcopy(self.snapshot_fn())
            self.since_best = 0
        else:
            self.since_best += 1
        return self.patience is not None and self.since_best >= self.patience

    def state_dict(self) -> dict[str, Any]:
        return {"best_score": self.best_score, "best_step": self.best_step, "best_state": self.best_state,
                "since_best": self.since_best, "history": [list(h) for h in self.history]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.best_score = float(state["best_score"])
        self.best_step = None if state["best_step"] is None else int(state["best_step"])
        self.best_state = state["best_state"]
        self.since_best = int(state["since_best"])
        self.history = [(int(s), float(v)) for s, v in state["history"]]
