"""Contract of every registered adversary (built-in or plugin), through :func:`robustgame.testing.check_adversary`."""

from __future__ import annotations

import pytest

from robustgame import available
from robustgame.testing import check_adversary


@pytest.mark.parametrize("name", available("adversary"))
def test_contract(name: str) -> None:
    check_adversary(name, history_len=6, in_channels=4)


@pytest.mark.parametrize("name", available("adversary"))
def test_contract_on_a_single_channel(name: str) -> None:
    """p = 1 (the ARIMA series): no channel is left out of a mask of [0, p − 1]."""
    check_adversary(name, history_len=5, in_channels=1)
