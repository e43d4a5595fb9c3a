"""Contract of every registered solver (built-in or plugin), through :func:`robustgame.testing.check_solver`."""

from __future__ import annotations

import pytest

from robustgame import available
from robustgame.testing import check_solver


@pytest.mark.parametrize("name", available("solver"))
def test_contract(name: str) -> None:
    check_solver(name, lr=2e-2)
