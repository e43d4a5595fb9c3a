"""Configuration files: named errors for bad files, aliases refused, non-finite numbers refused (issue 16)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from robustgame.errors import ConfigError
from robustgame.configuration.loader import dump_config, load_config, read_config_file, safe_load

QUICK = Path(__file__).resolve().parents[2] / "configs" / "arima_quick.yaml"


def _bomb(depth: int = 8, width: int = 9) -> str:
    """A 'billion laughs' file: ``width ** depth`` numbers from a few KB, inside controller.A."""
    lines = ["controller:", "  name: mpc_qp", f"  l0: &l0 [{', '.join(['1.0'] * width)}]"]
    for d in range(1, depth + 1):
        lines.append(f"  l{d}: &l{d} [{', '.join([f'*l{d - 1}'] * width)}]")
    lines.append(f"  A: *l{depth}")
    return "\n".join(lines) + "\n"


def test_an_alias_bomb_is_refused_in_under_a_second(tmp_path):
    text = _bomb()
    assert 300 < len(text) < 5000  # a few KB that would expand to 9**8 = 43 million numbers
    p = tmp_path / "bomb.yaml"
    p.write_text(text)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"aliases \(\*name\) are not allowed.*line 4"):
        load_config(p)
    assert time.perf_counter() - t0 < 1.0


def test_aliases_are_refused_in_overrides_too():
    with pytest.raises(ConfigError, match="aliases"):
        load_config(QUICK, ["controller.A=[&a [1.0], *a]"])


def test_dumped_configurations_have_no_aliases_and_load_back():
    shared = [1.0, 2.0]
    data = {"controller": {"name": "lq", "A": shared, "B": shared}}
    text = dump_config(data)
    assert "&" not in text and "*" not in text
    assert safe_load(text) == data


@pytest.mark.parametrize("content, match", [
    (b"42\n", "mapping of sections.*int"),
    (b"- dataset\n- forecaster\n", "mapping of sections.*list"),
    (b"just text\n", "mapping of sections.*str"),
    (b"name: caf\xe9\n", r"not UTF-8 text \(byte 9"),
    (b"", "is empty"),
])
def test_a_file_that_is_not_a_mapping_or_not_utf8_is_a_config_error(tmp_path, content, match):
    p = tmp_path / "c.yaml"
    p.write_bytes(content)
    with pytest.raises(ConfigError, match=match):
        load_config(p)
    with pytest.raises(ConfigError, match=match):
        read_config_file(p)


def test_top_level_data_that_is_not_a_mapping_is_a_config_error():
    with pytest.raises(ConfigError, match="mapping of sections"):
        load_config(data=[1, 2])  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="mapping of sections"):
        load_config(data=3, overrides=["game.iterations=1"])  # type: ignore[arg-type]


@pytest.mark.parametrize("override", [
    "game.lambda_f=.nan", "game.lambda_a=.inf", "pretrain.lr=.nan", "finetune.weight_decay=-.inf",
    "random.noise_std=.nan", "checkpoint.every_s=.nan", "game.tol=.nan", "checkpoint.every_s=1e400",
])
def test_non_finite_numbers_are_refused_wherever_a_number_must_be_finite(override):
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=f"{key} must be a finite number"):
        load_config(QUICK, [override])


def test_a_huge_integer_for_a_float_is_refused_not_an_overflow():
    with pytest.raises(ConfigError, match="game.lambda_f must be a finite number"):
        load_config(QUICK, [f"game.lambda_f={10**400}"])


@pytest.mark.parametrize("device", ["banana", "cuda:x", "7"])
def test_a_device_torch_does_not_know_is_a_config_error(device):
    with pytest.raises(ConfigError, match=f"device '{device}' is not a torch device"):
        load_config(QUICK, [f"device='{device}'"])


def test_yaml_12_floats_still_read_as_numbers():
    cfg = load_config(QUICK, ["solver.lr_min=1e-3", "game.lambda_f=2e0"])
    assert cfg.solver.args["lr_min"] == 1e-3 and cfg.game.lambda_f == 2.0
