"""robustgame._validation.all_finite against the elementwise test it replaces."""

from __future__ import annotations

import pytest
import torch

from robustgame._validation import all_finite, check_history
from robustgame.errors import InvalidInputError

BIG = torch.finfo(torch.float32).max


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_all_finite_agrees_with_the_elementwise_test(dtype) -> None:
    g = torch.Generator().manual_seed(0)
    cases = [torch.randn(50, 20, 8, generator=g, dtype=dtype), torch.zeros(0, 3, dtype=dtype)]
    for bad in (float("nan"), float("inf"), -float("inf")):
        t = torch.randn(50, 20, 8, generator=g, dtype=dtype)
        t[17, 3, 5] = bad
        cases.append(t)
    both = torch.randn(10, generator=g, dtype=dtype)
    both[2], both[7] = float("inf"), -float("inf")  # their sum is NaN: still caught
    cases.append(both)
    # finite values whose sum overflows: the fast sum is inf, the answer must still be True
    cases.append(torch.full((1000,), torch.finfo(dtype).max, dtype=dtype))
    for t in cases:
        assert all_finite(t) == bool(torch.isfinite(t).all())
    assert all_finite(torch.tensor([1, 2, 3]))  # integers are always finite


def test_a_history_with_nan_is_still_named_with_its_rows() -> None:
    h = torch.randn(6, 4, 2)
    h[4, 1, 0] = float("nan")
    with pytest.raises(InvalidInputError, match=r"NaN or inf \(batch rows \[4\]"):
        check_history(h, 4, 2, torch.float32, object(), "forecaster")
    h[4, 1, 0] = BIG
    h[5] = BIG  # finite, but the fast sum overflows: no error
    check_history(h, 4, 2, torch.float32, object(), "forecaster")
