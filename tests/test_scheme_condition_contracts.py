"""Every scheme and condition robustgame registers keeps its contract
(:func:`robustgame.testing.check_scheme`, :func:`robustgame.testing.check_condition`): each runs
in tiny real runs of the driver, resumes to the same numbers, and leaves the others' numbers
alone. A new built-in registration is checked here without a line added; a plugin's are checked
by its own tests, with options that make them tiny (this suite cannot know them)."""

import pytest

from robustgame.registry import REGISTRY
from robustgame.testing import check_condition, check_scheme


def builtin(kind: str) -> list[str]:
    """The names of ``kind`` that robustgame itself registers."""
    return [n for n in REGISTRY.available(kind) if REGISTRY.spec(kind, n).source.startswith("robustgame.")]

#: what a scheme or condition needs in the run besides itself (the condition that applies the
#: paper game's final adversary needs that game)
NEEDS = {"adversarial": ("original", "robust")}


@pytest.mark.parametrize("name", builtin("scheme"))
def test_every_scheme_keeps_the_contract(name):
    check_scheme(name)


@pytest.mark.parametrize("name", builtin("condition"))
def test_every_condition_keeps_the_contract(name):
    check_condition(name, schemes=NEEDS.get(name, ("original",)))


def test_every_builtin_is_checked():
    assert {"original", "robust", "robust_pgd", "oracle"} <= set(builtin("scheme"))
    assert {"original", "attack", "closed_loop"} <= set(builtin("condition"))


def test_the_scheme_check_catches_a_scheme_that_does_not_resume(monkeypatch):
    """A trainer whose state_dict forgets its optimiser resumes to other numbers: the check says so."""
    from robustgame.schemes import trainers

    saved = trainers.InnerMaxTrainer._state

    def forgetful(self):
        state = saved(self)
        state["optimizer"] = type(self.optimizer)(self.game_cost.forecaster.parameters(), lr=1.0).state_dict()
        return state

    monkeypatch.setattr(trainers.InnerMaxTrainer, "_state", forgetful)
    with pytest.raises(AssertionError, match=r"check_scheme\('robust_pgd'\) \[resume\].*differs from the uninterrupted"):
        check_scheme("robust_pgd")


def test_the_condition_check_catches_a_condition_that_changes_shared_inputs():
    """A condition that perturbs the prepared test set in place changes ``original``'s numbers."""
    from robustgame import keys, register
    from robustgame.conditions.base import ConditionBase, prepared_split
    from robustgame.registry import REGISTRY

    @register("condition", "in_place_noise")
    class InPlace(ConditionBase):
        def prepare(self, ctx, cache):
            test = prepared_split(ctx, cache, "test")
            test.get(keys.HISTORY).add_(0.5)  # the bug: the shared set itself changes
            return test

    try:
        with pytest.raises(AssertionError, match="must not modify shared inputs"):
            check_condition("in_place_noise")
    finally:
        REGISTRY.unregister("condition", "in_place_noise")
