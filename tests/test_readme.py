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
