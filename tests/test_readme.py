"""The README's ten-line example runs as printed, and its numbers are consistent."""

from __future__ import annotations

import re
from pathlib import Path

import torch

from robustgame import keys

README = Path(__file__).resolve().parents[1] / "README.md"


def _ten_line_block() -> str:
    text = README.read_text(encoding="utf-8")
    section = text.split("## Ten lines", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_ten_line_example_runs_and_its_terms_add_up(capsys) -> None:
    scope: dict = {}
    exec(compile(_ten_line_block(), str(README), "exec"), scope)
    out = scope["out"]
    printed = capsys.readouterr().out
    assert f"{out[keys.LOSS_GAME].item():.4f}" in printed
    total = out[keys.REGRET] + out[keys.FORECAST_PENALTY] + out[keys.PERTURBATION_PENALTY]
    torch.testing.assert_close(out[keys.LOSS_GAME], total.mean())
    # the controller's plan on the truth is optimal, so planning on any forecast costs ≥ 0 more
    assert (out[keys.REGRET] >= -1e-5).all()
    assert out[keys.GAME_COST].shape == (256,)


def test_the_ten_line_example_bounds_its_adversary_and_normalises_its_forecaster(capsys) -> None:
    scope: dict = {}
    exec(compile(_ten_line_block(), str(README), "exec"), scope)
    norm = scope["data"].normalizer
    adversary, forecaster = scope["adversary"], scope["forecaster"]
    assert adversary.bound is not None  # an unbounded adversary has no best response
    # the forecaster and the adversary normalise with the training split's statistics, as the runner's do
    torch.testing.assert_close(forecaster.history_norm.mean, norm.history_mean.to(forecaster.history_norm.mean))
    torch.testing.assert_close(forecaster.future_norm.std, norm.future_std.to(forecaster.future_norm.std))
    torch.testing.assert_close(adversary.history_norm.std, norm.history_std.to(adversary.history_norm.std))
    assert not forecaster.history_norm.is_identity
