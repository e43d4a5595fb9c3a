"""The controller contract, for every registered controller, through :func:`robustgame.testing.check_controller`."""

from __future__ import annotations

import pytest
import torch

from robustgame.controllers import ControllerBase
from robustgame.registry import available, make
from robustgame.testing import check_controller

NAMES = available("controller")


@pytest.mark.parametrize("name", NAMES)
def test_contract(name: str) -> None:
    check_controller(name)


@pytest.mark.parametrize("name", NAMES)
def test_contract_on_the_paper_problems(lib, name: str) -> None:
    """The two MPCs of the paper at their real horizons (25 and 20 steps)."""
    ctrl = lib.make_for_case(name, lib.arima_case())
    assert isinstance(ctrl, ControllerBase)
    check_controller(name, [lib.arima_case().kwargs, lib.lane_change_case().kwargs])


def test_make_accepts_nested_lists_and_tensors_alike(lib) -> None:
    case = lib.lane_change_case()
    as_lists = {k: (v.tolist() if isinstance(v, torch.Tensor) else v) for k, v in case.kwargs.items()}
    x0, ref = case.draw(3, seed=25)
    _, u_t = make("controller", "mpc_qp", **case.kwargs).solve(x0, ref)
    _, u_l = make("controller", "mpc_qp", **as_lists).solve(x0, ref)
    torch.testing.assert_close(u_l, u_t)
