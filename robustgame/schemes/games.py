"""The robust schemes (SPEC §4, §6): the paper's game against a network adversary (``robust``),
and the forecaster against the per-sample inner maximisation (``robust_pgd``), also on Data
Added's fresh draws (``robust_pgd_added``). Their training is in
:mod:`robustgame.schemes.game_training`; a scheme here says what it trains on."""

from __future__ import annotations

from typing import TYPE_CHECKING

from robustgame.registry import register
from robustgame.schemes.base import SchemeBase
from robustgame.schemes.finetuned import original_rows

if TYPE_CHECKING:
    from tensordict import TensorDict

    from robustgame.runner.build import Experiment
    from robustgame.runner.context import RunContext

__all__ = ["AttackedCopies", "PaperGame", "InnerMax", "InnerMaxAdded", "with_adv_mask"]


class AttackedCopies(SchemeBase):
    """A robust scheme whose training set is the original rows plus ``schemes.n_added`` copies of
    training rows (the same rows Random copies) that its adversary perturbs, flagged in ``adv_mask``."""

    def training_set(self, exp: "Experiment") -> "TensorDict":
        import torch

        from robustgame.seeding import seed_for
        from robustgame.runner.schemes import added_rows, n_added

        train = original_rows(exp)
        n = train.batch_size[0]
        idx = added_rows(n, n_added(exp), seed_for(exp.cfg.seed, "added-rows")).to(train.device)
        return with_adv_mask(torch.cat([train, train[idx].clone()], dim=0), n)


@register("scheme", "robust")
class PaperGame(AttackedCopies):
    """The paper's game: the configured solver plays the forecaster against the network adversary
    (the ``adversary`` section), ``game.iterations`` steps, with model selection on validation."""

    label, color = "Robust", "tab:red"

    def run(self, ctx: "RunContext") -> None:
        from robustgame.schemes.game_training import RobustGame

        RobustGame(self).run(ctx)


@register("scheme", "robust_pgd")
class InnerMax(AttackedCopies):
    """The forecaster against the per-sample inner maximisation (the ``pgd`` section): Adam steps
    on 𝒥 at δ* found by projected ascent in the box ``adversary.bound``·σ_H, with model
    selection on validation."""

    label, color = "Robust (PGD)", "tab:purple"
    needs_bound = True

    def run(self, ctx: "RunContext") -> None:
        from robustgame.schemes.game_training import RobustPGD

        RobustPGD(self).run(ctx)


@register("scheme", "robust_pgd_added")
class InnerMaxAdded(InnerMax):
    """``robust_pgd`` with Data Added's fresh draws as the rows it attacks: robustness and more
    data together."""

    label, color = "Robust (PGD, added data)", "tab:pink"
    splits = ("extra",)

    def training_set(self, exp: "Experiment") -> "TensorDict":
        from robustgame.datasets.schemes import data_added
        from robustgame.runner.schemes import n_added

        train = original_rows(exp)
        return with_adv_mask(data_added(train, exp.data.splits["extra"], n_added(exp)), train.batch_size[0])


def with_adv_mask(td: "TensorDict", n_original: int) -> "TensorDict":
    """``td`` with ``adv_mask`` ``[N]`` set: False on the first ``n_original`` rows (they stay
    clean), True on the rest (the adversary's)."""
    import torch

    from robustgame.schemes.trainers import ADV_MASK

    mask = torch.zeros(td.batch_size[0], dtype=torch.bool, device=td.device)
    mask[n_original:] = True
    td.set(ADV_MASK, mask)
    return td
