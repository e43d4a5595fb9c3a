"""What a scheme or a condition may ask of the run: the two protocols the driver implements.

Schemes (:mod:`robustgame.schemes`) and conditions (:mod:`robustgame.conditions`) are written
against these, never against the driver's classes, so the dependency points one way: the
driver (:mod:`robustgame.runner`) imports them, they import nothing of it. A test or a notebook
can hand them any object with these attributes.
"""

from __future__ import annotations

from typing import Any, Protocol

import torch
from tensordict import TensorDict

__all__ = ["ExperimentView", "RunView"]


class ExperimentView(Protocol):
    """An experiment built once from its configuration: data, controller and model factories.

    Attributes:
        cfg: the whole configuration (``cfg.seed``, ``cfg.game``, ``cfg.section(name)``, ...).
        data: the dataset's splits (``data.splits[name]``, TensorDicts ``[N]`` with ``history``
            ``[N, H, p]``, ``future`` ``[N, F, q]``, ``x0`` ``[N, n]``), ``data.info``,
            ``data.normalizer``, ``data.real`` and ``data.dataset``.
        controller: the configured MPC, ``solve(x0 [N, n], reference [N, F, q]) -> (x, u)``.
        channels: the history channels the adversary may perturb (``None``: all).
    """

    cfg: Any
    data: Any
    controller: Any
    channels: list[int] | None

    def forecaster(self, state: dict | None = None, *, eval_mode: bool = False) -> torch.nn.Module:
        """A forecaster as configured: fresh (seeded), or with ``state`` loaded."""

    def adversary(self, state: dict | None = None, *, eval_mode: bool = False) -> torch.nn.Module:
        """The configured network adversary: fresh (seeded), or with ``state`` loaded."""

    def inner_max(self, *, steps: int, restarts: int = 1, norm: str = "sign", step_size: float | None = None,
                  seed: int = 0, bound: float | list[float] | None = None) -> torch.nn.Module:
        """A per-sample PGD maximiser of 𝒥 in the threat model's box (or in ``bound``·σ_H)."""

    def per_sample_adversary(self, name: str, *, bound: float | list[float] | None = None,
                             history_len: int | None = None, **args: Any) -> torch.nn.Module:
        """The registered per-sample adversary ``name`` (``"random_search"``, ``"pgd"``, ...) with
        its own ``args``, in the threat model's box (or in ``bound``·σ_H); ``history_len``: the
        length of what it perturbs where that is not one history (default: H)."""

    def solver(self, forecaster: torch.nn.Module, adversary: torch.nn.Module) -> Any:
        """The configured game solver over the two players' parameters."""

    def game_cost(self, forecaster: torch.nn.Module, adversary: Any = None) -> Any:
        """𝒥 (:class:`~robustgame.costs.GameCost`) with the run's λ's and scales."""

    def cost_kwargs(self) -> dict[str, Any]:
        """The reported per-sample cost's settings (λ's, scales, batch size) for
        :func:`robustgame.scoring.per_sample_costs`, the same for every scheme and condition."""

    def stat(self, name: str) -> torch.Tensor:
        """A training-data statistic (``history_std`` ``[p]``, ``future_std`` ``[q]``, ...)."""

    def data_ref(self, ref: Any, where: str) -> TensorDict:
        """The data set a :class:`~robustgame.data_ref.DataRef` names (built once per run)."""


class RunView(Protocol):
    """One run in progress, as its phases see it.

    Attributes:
        exp: the experiment (:class:`ExperimentView`).
        cfg: ``exp.cfg``.
        state: what the checkpoint saves (the driver's; read ``models``, ``logs`` and ``left``
            through the attributes below).
        models: scheme name -> the trained forecaster's ``state_dict``; ``"pretrained"`` is the
            forecaster every scheme starts from.
        logs: phase name -> that phase's log (lists of per-step values).
        progress: whether progress bars are shown.
    """

    exp: ExperimentView
    cfg: Any
    state: dict[str, Any]
    models: dict[str, Any]
    logs: dict[str, Any]
    progress: bool

    def run_steps(self, name: str, trainer: Any) -> None:
        """Step ``trainer`` until done as phase ``name``: checkpointed every
        ``checkpoint.every_s`` seconds and on Ctrl-C, and resumed bit for bit. A trainer has
        ``step() -> dict``, ``done``, ``total``, ``position``, ``state_dict()`` and
        ``load_state_dict()``."""

    def note(self, msg: str) -> None:
        """Log a line (and print it above the progress bars)."""

    def seed_phase(self, name: str) -> None:
        """Seed torch's and NumPy's global generators from the run's seed and ``name``."""

    def leave(self, scheme: str, key: str, value: Any) -> None:
        """Keep ``value`` (plain data or a ``state_dict``) for others to read: the checkpoint
        saves it, and :meth:`left` returns it (e.g. the paper game's final adversary)."""

    def left(self, scheme: str, key: str) -> Any:
        """What scheme ``scheme`` left under ``key`` (``KeyError`` naming what there is)."""

    def timed(self, name: str) -> Any:
        """``with ctx.timed(name):`` records the block's wall time under ``timing[name]``."""
